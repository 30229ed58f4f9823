"""Cost of the EKF's run-time health checks (``python benchmarks/bench_health.py``).

Default robot, modal truth at 50 Hz, strings and joints messages; ``Tracker.fuse`` per message
with the health monitor (``iscr_fusion/estimation/health.py``: a Cholesky check of the
covariance every message, the NIS bookkeeping of the divergence test) and with it switched
off, interleaved in one run, best of 7 each.  Prints messages per second of both and their ratio.
"""

from __future__ import annotations

import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(seconds: float = 40.0, repeat: int = 7) -> None:
    from iscr_fusion.estimation.tracker import Tracker
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    sim = simulate(robot, duration=seconds, rate=50.0, seed=1)
    msgs = sorted([Measurement(t, "strings", d) for t, d in sim.strings] +
                  [Measurement(t, "joints", d) for t, d in sim.joints], key=lambda m: (m.t_ns, m.kind != "strings"))

    def run(health: bool) -> float:
        tr = Tracker(robot)
        if not health:
            tr.health.innovation = lambda *a: None  # type: ignore[method-assign]
            tr.health.after = lambda m, e: e  # type: ignore[method-assign]
        t0 = time.perf_counter()
        for m in msgs:
            tr.fuse(m)
        return len(msgs) / (time.perf_counter() - t0)

    off, on = [], []
    for _ in range(repeat):
        off.append(run(False))
        on.append(run(True))
    print(f"{len(msgs)} messages: without health checks {max(off):.0f} msg/s, with {max(on):.0f} msg/s, "
          f"ratio {max(on) / max(off):.3f} (best of {repeat}, interleaved)")


if __name__ == "__main__":
    main()
