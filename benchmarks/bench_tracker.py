"""Tracker speed and accuracy beside the per-sample static solve (``python benchmarks/bench_tracker.py``).

Default robot; every step carries the strings of both segments and the joints message (the
encoders and, as on the default robot's joints topic, the actuation tendons), one
``Tracker.update`` per step, truth from the modal model (smooth motion), 50 Hz.  Printed side
by side, measured in one run: updates per second without and with the tip covariance, the
static solve's samples per second (best of 3 runs each), and each method's tip-position RMS error.  The last two rows
drop the tendons (encoders only): then each segment's 4 strings leave one of its 5 modes
unobservable (``iscr-fusion analyze``) and the EKF's random walk lets it drift.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(n: int = 2000) -> None:
    from iscr_fusion.estimation.static import solve_shape
    from iscr_fusion.estimation.tracker import Tracker
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    sim = simulate(robot, duration=(n - 1) / 50.0, rate=50.0, seed=1)
    enc = {j.name for j in robot.joints}
    all_steps = [(t, d, dict(dj)) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]
    enc_steps = [(t, d, {k: v for k, v in dj.items() if k in enc}) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]
    truth = sim.truth_tip[:, :3, 3]
    steps = all_steps

    def run(with_cov: bool) -> tuple[float, float]:
        tr = Tracker(robot)
        err = []
        t0 = time.perf_counter()
        for (t, s, j) in steps:
            est = tr.update(t, strings=s, joints=j)
            if with_cov:
                est.tip_cov
            err.append(est.tip[:3, 3])
        dt = time.perf_counter() - t0
        return len(steps) / dt, float(np.sqrt(np.mean(np.sum((np.array(err) - truth) ** 2, axis=1))))

    def static() -> tuple[float, float]:
        x = None
        err = []
        t0 = time.perf_counter()
        for (t, s, j) in steps:
            sol = solve_shape(robot, {**s, **j}, prior=True, x0=x)
            x = sol.mean
            err.append(robot.tip(x)[:3, 3])
        dt = time.perf_counter() - t0
        return len(steps) / dt, float(np.sqrt(np.mean(np.sum((np.array(err) - truth) ** 2, axis=1))))

    def best(fn, *a) -> tuple[float, float]:
        return max((fn(*a) for _ in range(3)), key=lambda r: r[0])  # best of 3: the machine is noisy

    rows = [("Tracker.update (EKF), no tip covariance", best(run, False)),
            ("Tracker.update (EKF) + tip covariance", best(run, True)),
            ("static solve per sample (seed baseline)", best(static))]
    steps = enc_steps
    rows += [("encoders only: EKF + tip covariance", best(run, True)),
             ("encoders only: static solve per sample", best(static))]
    print(f"{n} steps, default robot, strings of both segments + encoders and tendons per step")
    print(f"{'method':44s} {'per second':>11s} {'tip RMS [mm]':>13s}")
    for name, (rate, e) in rows:
        print(f"{name:44s} {rate:11.0f} {e * 1e3:13.2f}")
    print(f"EKF with tip covariance / static: {rows[1][1][0] / rows[2][1][0]:.1f}x the rate, "
          f"{rows[2][1][1] / rows[1][1][1]:.1f}x lower error")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
