"""Smoothing benchmark on the default robot: time and peak memory vs the number of states.

``python benchmarks/bench_smoother.py [N ...]`` (default 2000 10000 50000).  Each size runs in
its own process (so its peak resident memory is its own): a recording of N strings messages at
50 Hz (strings of both segments; encoders and tendons at 50 Hz too), truth from the modal
model's random walk, readings with the described noise.  Printed per size: the batch smoother
with every marginal covariance (EKF initialisation, Gauss–Newton, marginals), its cost per
state, the tip covariance of every state, and the peak RSS; then the per-state cost at the
largest size against the smallest.
"""

from __future__ import annotations

import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit, row, run_measured

ROOT = Path(__file__).resolve().parents[1]


def one(n: int) -> dict:
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    from iscr_fusion.estimation.propagate import strain_columns, stretched_tip_with_covariance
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
    Smoother(robot).smooth(meas[:100])  # warm caches and compiled kernels (not part of the timing)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    res = Smoother(robot).smooth(meas)
    t_smooth = time.perf_counter() - t0
    t0 = time.perf_counter()
    strain = strain_columns(robot, res.state_names)  # the tip stretched by the axial strains, as the outputs are
    for m, P in zip(res.means, res.covs):
        stretched_tip_with_covariance(robot, m, P, res.n_q, strain)
    t_tip = time.perf_counter() - t0
    return {"n": n, "smooth_s": t_smooth, "tip_cov_s": t_tip, "iterations": res.info["iterations"],
            "breakdown": res.info["time"], "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_before_mb": rss0}


def measure(sizes: list[int]) -> list[dict]:
    rows = []
    per = {}
    for n in sizes:
        _, _, out, _ = run_measured([sys.executable, __file__, "--one", str(n)], timeout=7200)
        r = json.loads(out.strip().splitlines()[-1])
        per[n] = r["smooth_s"] / n * 1e6
        aim = "< 5" if n == 10000 else None
        rows.append(row(f"smooth.{n}", "smoother", f"smoother, {n:,} states, every marginal", r["smooth_s"], "s", aim,
                        f"{r['iterations']}; {r['breakdown']}"))
        rows.append(row(f"smooth.{n}.per", "smoother", f"  per state ({n:,})", per[n], "us"))
        rows.append(row(f"smooth.{n}.rss", "smoother", f"  peak RSS ({n:,})", r["peak_rss_mb"], "MB",
                        "< 1000" if n == 50000 else None))
        rows.append(row(f"smooth.{n}.tip", "smoother", f"  + tip covariance of every state ({n:,})", r["tip_cov_s"],
                        "s"))
    if len(sizes) > 1:
        lo, hi = min(sizes), max(sizes)
        rows.append(row("smooth.scaling", "smoother", f"per-state cost at {hi:,} / at {lo:,}", per[hi] / per[lo], "x",
                        "<= 1.2"))
    return rows


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--one":
        print(json.dumps(one(int(sys.argv[2]))))
    else:
        sizes = [int(a) for a in sys.argv[1:] if not a.startswith("--")] or [2000, 10000, 50000]
        emit(measure(sizes), "smoother on the default robot (each size in its own process)")
