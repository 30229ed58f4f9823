"""Smoothing benchmark on the default robot: time and peak memory vs the number of states.

``python benchmarks/bench_smoother.py [N ...]`` (default 2000 10000 50000).  Each size runs in
its own process (so its peak resident memory is its own): a recording of N strings messages at
50 Hz (strings of both segments; encoders and tendons at 50 Hz too), truth from the modal
model's random walk, readings with the described noise.  Printed per size: the batch smoother
(build + EKF initialisation, Gauss–Newton, marginal covariances of every state), the tip
covariance of every state, the per-state cost, and the peak RSS.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def one(n: int) -> dict:
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    from iscr_fusion.estimation.propagate import tip_with_covariance
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    layout = StateLayout(robot)
    suite = SensorSuite(layout)
    rng = np.random.default_rng(0)
    dt = 0.02
    _, Q = layout.process(dt)
    q = np.sqrt(np.diag(Q)) * 0.3  # gentle motion
    x = np.zeros(layout.size)
    sig = {nm: s for m in suite.models for nm, s in zip(m.names, m.sigma)}
    strings = {nm for s in robot.segments for nm in s.strings.names}
    meas = []
    for k in range(n):
        x = x + rng.normal(size=layout.size) * q
        t = int(round(k * dt * 1e9))
        z = {nm: v + rng.normal() * sig[nm] for nm, v in suite.predict(x).items()}
        meas.append(Measurement(t, "strings", {k2: v for k2, v in z.items() if k2 in strings}))
        meas.append(Measurement(t, "joints", {k2: v for k2, v in z.items() if k2 not in strings}))
    t0 = time.perf_counter()
    res = Smoother(robot).smooth(meas)
    t_smooth = time.perf_counter() - t0
    t0 = time.perf_counter()
    for m, P in zip(res.means, res.covs):
        tip_with_covariance(robot, m, P)
    t_tip = time.perf_counter() - t0
    return {"n": n, "smooth_s": t_smooth, "tip_cov_s": t_tip, "iterations": res.info["iterations"],
            "breakdown": res.info["time"], "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--one":
        print(json.dumps(one(int(sys.argv[2]))))
        return
    sizes = [int(a) for a in sys.argv[1:]] or [2000, 10000, 50000]
    print(f"{'states':>7s} {'smooth [s]':>11s} {'us/state':>9s} {'+ tip cov [s]':>14s} {'peak RSS [MB]':>14s}  "
          "iterations; breakdown")
    for n in sizes:
        out = subprocess.run([sys.executable, __file__, "--one", str(n)], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['n']:7d} {r['smooth_s']:11.2f} {r['smooth_s'] / n * 1e6:9.0f} {r['tip_cov_s']:14.2f} "
              f"{r['peak_rss_mb']:14.0f}  {r['iterations']}; {r['breakdown']}", flush=True)


if __name__ == "__main__":
    main()
