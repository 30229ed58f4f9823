"""Noise tuning: its time, and the estimators' error and NEES with hand-set and tuned noise, in one run.

``python benchmarks/bench_tune.py [--robot R.yaml] [--bag BAG] [--duration 60] [--rate 50] [--seed 0]
[--methods] [--pin] [--inextensible] [--modes 2,2,2]``

Without ``--bag``, simulates a Cosserat-truth recording of the robot (default: the shipped
``iscr.yaml``, 60 s at 50 Hz, scenario ``unloaded_motion``).  Prints the tuning time and its
summary, then per estimator (EKF, smoother) and noise (hand-set, tuned) the tip error (mean,
RMS) and the tip NEES with linear and unscented propagation.  ``--methods`` also times Fisher
scoring, L-BFGS-B and EM side by side on the same recording (evaluations, time, log-likelihood);
``--pin`` adds the tuned description with its weakly observable directions pinned;
``--inextensible`` adds the robot without its axial-strain states (hand-set and tuned).
``--readme`` also writes the estimators' table into ``benchmarks/README.md`` (between its
``bench-tune`` markers, under a line with the run's settings, the machine and the tuning time),
which ``benchmarks/readme.py`` copies into the top-level README (``make bench`` does both).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench-tune:begin -->", "<!-- bench-tune:end -->"
"""Where ``--readme`` writes the table in ``benchmarks/README.md``."""
HEADER = "| estimator, noise (motion) | tip mean [mm] | tip RMS [mm] | tip NEES linear | tip NEES unscented | run [s] |"
"""The header of the Markdown table (tip NEES of 3 is consistent)."""


def evaluate(robot, res, truth_tip, propagation):
    from iscr_fusion.estimation.propagate import to_estimates
    err, nees = [], []
    for est in to_estimates(robot, res, points_per_segment=2, propagation=propagation):
        if est.t_ns not in truth_tip:
            continue
        T, C = est.tip, est.tip_cov
        e = truth_tip[est.t_ns][:3, 3] - T[:3, 3]
        err.append(np.linalg.norm(e))
        nees.append(float(e @ np.linalg.solve(C[:3, :3], e)))
    return 1e3 * float(np.mean(err)), 1e3 * float(np.sqrt(np.mean(np.square(err)))), float(np.mean(nees))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", type=Path, default=ROOT / "datasets" / "robots" / "iscr.yaml")
    ap.add_argument("--bag", type=Path, default=None)
    ap.add_argument("--scenario", default="unloaded_motion")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", action="store_true", help="also compare scoring, L-BFGS-B and EM")
    ap.add_argument("--pin", action="store_true", help="also the tuned description with weak directions pinned")
    ap.add_argument("--no-smoother", action="store_true")
    ap.add_argument("--modes", default=None, help="Chebyshev terms n_x,n_y,n_z of every segment (e.g. 2,2,2)")
    ap.add_argument("--inextensible", action="store_true",
                    help="also tune and run the robot without its axial-strain states, side by side")
    ap.add_argument("--readme", action="store_true", help="write the table into benchmarks/README.md")
    a = ap.parse_args()
    from readme import machine
    where = machine()
    from iscr_fusion.cli.tuning import format_result
    from iscr_fusion.estimation.replay import run_tracker
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.tracker import TrackerParams
    from iscr_fusion.estimation.tune import tune
    from iscr_fusion.io.bags import read_for_robot, write_simulation
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.resources import scenario_file
    from iscr_fusion.simulation.scenario import Scenario
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(a.robot)
    if a.modes:
        modes = [int(v) for v in a.modes.split(",")]
        robot = Robot.from_dict({**robot.description, "chain": [
            {**e, "modes": modes} if e["type"] == "continuum" else e for e in robot.description["chain"]]})
        print(f"modes {modes} on every segment")
    with tempfile.TemporaryDirectory() as tmp:
        bag = a.bag
        if bag is None:
            t0 = time.perf_counter()
            sim = simulate(robot, duration=a.duration, rate=a.rate, seed=a.seed, truth="cosserat",
                           scenario=Scenario.from_yaml(scenario_file(a.scenario)))
            bag = Path(tmp) / "rec"
            write_simulation(sim, bag)
            print(f"simulated {a.duration:g} s at {a.rate:g} Hz of {robot.name} (Cosserat truth, {a.scenario}, "
                  f"seed {a.seed}) in {time.perf_counter() - t0:.1f} s")
        rec = read_for_robot(bag, robot)
    ms = rec.measurements
    print(f"{len(ms)} messages ({len(rec.strings)} strings)")
    t0 = time.perf_counter()
    res = tune(robot, ms)
    t_tune = time.perf_counter() - t0
    print(f"tune: {t_tune:.1f} s for {len(ms)} messages (aim < 30 s)")
    print(format_result(res))
    tuned = res.tuned_robot
    variants = [("hand-set", robot, str(robot.description.get("motion", "random_walk"))),
                ("tuned", tuned, res.motion)]
    if a.inextensible:
        plain = Robot.from_dict({**robot.description, "chain": [
            {k: v for k, v in e.items() if not k.startswith("axial_strain")} for e in robot.description["chain"]]})
        t1 = time.perf_counter()
        res_plain = tune(plain, ms)
        t_plain = time.perf_counter() - t1
        print(f"tune without the axial-strain states: {t_plain:.1f} s")
        variants += [("hand-set, inextensible", plain, variants[0][2]),
                     ("tuned, inextensible", res_plain.tuned_robot, res_plain.motion)]
    if a.pin:
        from iscr_fusion.estimation.weak import mean_state, pin_weak_directions
        ekf0 = run_tracker(tuned, ms, TrackerParams(motion=res.motion))
        pinned, notes = pin_weak_directions(tuned, ms, mean_state(ekf0.means, ekf0.n_q))
        print("pinned: " + "; ".join(notes))
        variants.append(("tuned + pinned", pinned, res.motion))
    rows = []
    for label, rb, motion in variants:
        t1 = time.perf_counter()
        ekf = run_tracker(rb, ms, TrackerParams(motion=motion))
        rows.append((f"EKF, {label} ({motion})", ekf, rb, time.perf_counter() - t1))
        if not a.no_smoother:
            t1 = time.perf_counter()
            sm = Smoother(rb, motion=motion).smooth(ms)
            rows.append((f"smoother, {label} ({motion})", sm, rb, time.perf_counter() - t1))
    print(f"\n{'estimator, noise':44s} {'tip mean':>9s} {'tip RMS':>8s} {'NEES lin':>9s} {'NEES UT':>8s} "
          f"{'run [s]':>8s}   (tip error in mm; NEES 3 is consistent)")
    md = [HEADER, "|---|" + "---:|" * (HEADER.count("|") - 2)]
    for label, r, rb, dt in rows:
        mean, rms, nees_l = evaluate(rb, r, rec.truth_tip, "linear")
        _, _, nees_u = evaluate(rb, r, rec.truth_tip, "unscented")
        print(f"{label:44s} {mean:9.2f} {rms:8.2f} {nees_l:9.2f} {nees_u:8.2f} {dt:8.1f}")
        md.append(f"| {label} | {mean:.2f} | {rms:.2f} | {nees_l:.2f} | {nees_u:.2f} | {dt:.1f} |")
    if a.readme:
        from readme import write_bench_block
        flags = " ".join(sys.argv[1:])
        source = f"`{a.bag.name}`" if a.bag else (f"{robot.name}, Cosserat truth, `{a.scenario}`, {a.duration:g} s at "
                                                   f"{a.rate:g} Hz, seed {a.seed}")
        plain_note = f"; {t_plain:.1f} s without the axial-strain states" if a.inextensible else ""
        caption = (f"Measured with `benchmarks/bench_tune.py {flags}` on {where}: {source}, {len(ms)} messages; "
                   f"tune took {t_tune:.1f} s (aim: under 30 s{plain_note}) and chose {res.motion} by likelihood.")
        path = write_bench_block(BEGIN, END, caption + "\n\n" + "\n".join(md),
                                 "Hand-set against tuned noise (`bench_tune.py --readme`, run by `make bench`)")
        print(f"wrote {path}", file=sys.stderr)
    from iscr_fusion.estimation.propagate import to_estimates
    label, r, rb, _ = rows[-1]
    times = {}
    for prop in ("linear", "unscented"):
        t1 = time.perf_counter()
        to_estimates(rb, r, propagation=prop)
        times[prop] = time.perf_counter() - t1
    print(f"\ntip + backbone covariances of {len(r.t_ns)} estimates ({label}): linear {times['linear']:.1f} s, "
          f"unscented {times['unscented']:.1f} s ({times['unscented'] / max(times['linear'], 1e-9):.1f}x)")
    if a.methods:
        print(f"\n{'method':10s} {'time [s]':>9s} {'linearised evals':>17s} {'EKF passes':>11s} "
              f"{'log-likelihood':>15s}")
        for method in ("scoring", "lbfgs", "em"):
            t1 = time.perf_counter()
            r = tune(robot, ms, method=method)
            f = r.fits[r.motion]
            evals = sum(x.evaluations for x in r.fits.values())
            passes = sum(x.passes for x in r.fits.values())
            print(f"{method:10s} {time.perf_counter() - t1:9.1f} {evals:17d} {passes:11d} {r.loglik_after:15.1f}  "
                  f"({r.motion}, {f.passes} passes)")


if __name__ == "__main__":
    sys.exit(main())
