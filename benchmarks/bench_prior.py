"""The mechanics prior (issue 21): its cost, the EKF's speed with its basis, and the estimators'
tip figures on Cosserat truth under loads the prior was not fitted on
(``python benchmarks/bench_prior.py [--samples N] [--seeds K] [--skip-timing]``).

1. ``iscr-fusion prior`` on the default robot (``datasets/robots/iscr.yaml``, ``--samples N``,
   default 100, one process): wall and CPU time, rods dropped, Monte-Carlo error.
2. EKF updates per second (strings of both segments and the joints message per update, tip
   covariance after each) with the default basis ``[2, 2, 1]`` and with the prior's ``[5, 5, 3]``,
   measured side by side in this run, alternating (best of 3, CPU time), and their ratio.
3. On ``single_segment.yaml`` (modes [3, 3, 1]) against the shipped ``single_segment_prior.yaml``
   (modes [6, 6, 3], 160 rods): Cosserat recordings (3 s at 10 Hz; a distributed load, a force at
   mid-segment, a tip moment; lateral tip deflection about 0.3 of the length; seeds 0..K-1), the
   EKF and the smoother hand-set, tuned on the recording (no truth), with the prior, and with the
   prior and the noise tuned on the recording (``tune`` on the prior's description): mean tip
   error, tip NEES (3 ideal), share inside the 95% bound, after the first second; then the issue's
   aims (NEES in [1.5, 5.5], coverage >= 85%, error within 10% of the tuned estimator) per row.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests" / "simulation")]


def timing(samples: int, given: Path | None) -> None:
    from iscr_fusion.estimation.tracker import Tracker
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    with tempfile.TemporaryDirectory() as tmp:
        out = given if given is not None else Path(tmp) / "iscr_prior.yaml"
        cmd = [sys.executable, "-m", "iscr_fusion", "prior", "--robot", str(ROOT / "datasets/robots/iscr.yaml"),
               "--out", str(out), "--samples", str(samples)]
        if given is None:
            t0 = time.perf_counter()
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            p = subprocess.run(cmd, capture_output=True, text=True)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            wall = time.perf_counter() - t0
            if p.returncode:
                raise SystemExit(p.stderr)
            print(f"iscr-fusion prior, default robot, {samples} rods: {wall:.1f} s wall, "
                  f"{r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime:.1f} s CPU")
            print("  " + "\n  ".join(p.stdout.strip().splitlines()))
        base = Robot.from_yaml(ROOT / "datasets/robots/iscr.yaml")
        pri = Robot.from_yaml(out)
        sim = simulate(base, duration=20.0, rate=50.0, seed=1)
        steps = [(t, d, dict(dj)) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]

        def rate(robot: Robot) -> float:
            tr = Tracker(robot)
            c0 = time.process_time()
            for t, s, j in steps:
                tr.update(t, strings=s, joints=j).tip_cov
            return len(steps) / (time.process_time() - c0)

        best = {"default [2, 2, 1]": 0.0, "prior [5, 5, 3]": 0.0}
        for _ in range(3):
            best["default [2, 2, 1]"] = max(best["default [2, 2, 1]"], rate(base))
            best["prior [5, 5, 3]"] = max(best["prior [5, 5, 3]"], rate(pri))
        a, b = best.values()
        print(f"EKF updates/s with the tip covariance (best of 3, alternating): default basis {a:,.0f}, "
              f"prior's basis {b:,.0f}, ratio {b / a:.2f}")


def accuracy(seeds: int, prior_robot: Path) -> None:
    from prior_testing import ESTIMATORS, KINDS, loaded_recording, tip_figures, tuned

    from iscr_fusion.kinematics.robot import Robot
    base = Robot.from_yaml(ROOT / "datasets/robots/single_segment.yaml")
    pri = Robot.from_yaml(prior_robot)
    rows: dict[tuple[str, str, str], list] = {}
    for kind in KINDS:
        for seed in range(seeds):
            rec = loaded_recording(base, kind, seed)
            tb, tp = tuned(base, rec), tuned(pri, rec)
            for label, robot in (("hand-set", base), ("tuned", tb), ("prior", pri), ("prior, tuned", tp)):
                for name, run in ESTIMATORS.items():
                    f = tip_figures(robot, run(robot, rec), rec)
                    rows.setdefault((kind, name, label), []).append(f)
                    print(f"  {kind} seed {seed} {name} {label}: {f.error_mm:.2f} mm, NEES {f.nees:.2f}, "
                          f"{100 * f.coverage:.0f}% inside", flush=True)
    print("\n| load | estimator | noise | tip error [mm] | tip NEES | inside 95% | aims (NEES, coverage, error) |")
    print("|---|---|---|---:|---:|---:|---|")
    for (kind, name, label), figs in rows.items():
        e = np.mean([f.error_mm for f in figs])
        n = np.mean([f.nees for f in figs])
        c = np.mean([f.coverage for f in figs])
        aims = ""
        if label.startswith("prior"):
            t = [f.error_mm for f in rows[(kind, name, "tuned")]]
            ok_n = all(1.5 <= f.nees <= 5.5 for f in figs)
            ok_c = all(f.coverage >= 0.85 for f in figs)
            ok_e = all(f.error_mm <= 1.1 * te for f, te in zip(figs, t))
            aims = ", ".join("met" if ok else "NOT met" for ok in (ok_n, ok_c, ok_e)) + " (every seed)"
        print(f"| {kind} | {name} | {label} | {e:.2f} | {n:.2f} | {100 * c:.0f}% | {aims} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--prior-robot", type=Path, default=ROOT / "datasets/robots/single_segment_prior.yaml",
                    help="the single-segment description with a prior for the accuracy table (default the shipped one)")
    ap.add_argument("--prior", type=Path, default=None,
                    help="an iscr.yaml prior already made (the EKF's speed only, no prior run timed)")
    a = ap.parse_args()
    if not a.skip_timing:
        timing(a.samples, a.prior)
    if not a.skip_accuracy:
        accuracy(a.seeds, a.prior_robot)


if __name__ == "__main__":
    main()
