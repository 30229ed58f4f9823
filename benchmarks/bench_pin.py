"""Weakly observable directions: hand-set, tuned, and tuned with the weak directions pinned (dropped),
over noise draws of Cosserat-truth recordings (``python benchmarks/bench_pin.py [--draws 10]``).

Robots: the shipped ``single_segment.yaml`` (8 strings, two helical: the twist is seen to first
order) and the same segment with every string parallel (the twist is not seen to first order:
``iscr-fusion analyze`` reports it).  Per robot and draw: a 10 s, 20 Hz Cosserat recording
(``unloaded_motion``, seed = draw); the smoother with the hand-set noise, with the noise tuned on
the recording, and with the twist mode dropped and the noise tuned again.  Prints the mean over
the draws of the tip error [mm] and the tip NEES (unscented propagation; 3 is consistent).
``--strain`` estimates the segment's axial strain too (``axial_strain_sigma``).
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--strain", action="store_true", help="estimate the segment's axial strain too")
    a = ap.parse_args()
    import yaml

    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.tune import tune
    from iscr_fusion.estimation.types import Measurement, sorted_by_time
    from iscr_fusion.estimation.weak import weak_directions
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.scenario import Scenario
    from iscr_fusion.simulation.simulate import simulate
    d = yaml.safe_load((ROOT / "datasets" / "robots" / "single_segment.yaml").read_text())
    if a.strain:
        d["chain"][0].update(axial_strain_sigma=5e-4, axial_strain_process_sigma=1e-4)
    par = copy.deepcopy(d)
    for p in par["chain"][0]["strings"]:
        if p["routing"] == "helical":
            p["routing"] = "parallel"
            del p["turns"]
    sc = Scenario.from_yaml(ROOT / "datasets" / "scenarios" / "unloaded_motion.yaml")

    def stats(robot, res, truth):
        err, nees = [], []
        for est, T in zip(to_estimates(robot, res, 2, "unscented"), truth):
            C = est.tip_cov
            e = T[:3, 3] - est.tip[:3, 3]
            err.append(np.linalg.norm(e))
            nees.append(float(e @ np.linalg.solve(C[:3, :3], e)))
        return 1e3 * float(np.mean(err)), float(np.mean(nees))

    for label, desc in (("single_segment (2 helical strings)", d), ("single segment, all strings parallel", par)):
        robot = Robot.from_dict(desc)
        print(f"\n{label}: weak directions at a bend: "
              + "; ".join(w.describe() for w in weak_directions(robot, None, _bent(robot))))
        rows: dict[str, list[tuple[float, float]]] = {"hand-set": [], "tuned": [], "tuned, twist dropped": []}
        for draw in range(a.draws):
            sim = simulate(robot, duration=a.duration, rate=a.rate, seed=draw, truth="cosserat", scenario=sc)
            ms = sorted_by_time([Measurement(t, "strings", x) for t, x in sim.strings]
                                + [Measurement(t, "joints", x) for t, x in sim.joints])
            rows["hand-set"].append(stats(robot, Smoother(robot).smooth(ms), sim.truth_tip))
            res = tune(robot, ms)
            tuned = res.tuned_robot
            rows["tuned"].append(stats(tuned, Smoother(tuned, motion=res.motion).smooth(ms), sim.truth_tip))
            dd = copy.deepcopy(tuned.description)
            dd["chain"][0]["modes"][2] = 0
            res2 = tune(Robot.from_dict(dd), ms, params=("process", "sensors"), motion=res.motion)
            t2 = res2.tuned_robot
            rows["tuned, twist dropped"].append(stats(t2, Smoother(t2, motion=res.motion).smooth(ms), sim.truth_tip))
        print(f"  {'smoother noise':24s} {'tip error [mm]':>15s} {'tip NEES':>9s}   ({a.draws} draws)")
        for k, v in rows.items():
            print(f"  {k:24s} {np.mean([e for e, _ in v]):15.2f} {np.mean([n for _, n in v]):9.2f}")


def _bent(robot):
    x = robot.zero_state()
    x[robot.slices["seg1"].start] = 4.0
    return x


if __name__ == "__main__":
    main()
