"""``static`` against ``track``, messages per second side by side (``python benchmarks/bench_static.py [N]``).

Default robot, modal truth (smooth motion), 50 Hz, N steps (default 2000): a strings and a joints
message per step, as a recording holds them.  Measured in one run, the methods alternating (best of
3 rounds each, CPU time of this process; the machine is shared):

* ``track``'s estimator: :func:`~iscr_fusion.estimation.replay.run_tracker` (the online session,
  the EKF with its health and fault checks);
* ``static``'s estimator: :func:`~iscr_fusion.estimation.replay.run_static` (the batched solve of
  :func:`~iscr_fusion.estimation.static.solve_shapes`, with the fault checks);
* the same solve one sample at a time: :func:`~iscr_fusion.estimation.static.solve_shape` once per
  strings message, warm-started from the previous solution (as ``static`` ran before issue 23,
  which also spent its end game below the resolution of ``f``), on the first ``N/8`` steps;

messages per second of each (all messages of the recording over the estimator's time), the
ratios static / track and batched / per-sample, and each method's tip-position RMS error.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit, row

ROOT = Path(__file__).resolve().parents[1]


def measure(n: int = 2000) -> list[dict]:
    from iscr_fusion.estimation.replay import run_static, run_tracker
    from iscr_fusion.estimation.static import solve_shape
    from iscr_fusion.estimation.types import Measurement, nearest_indices, strings_of
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    sim = simulate(robot, duration=(n - 1) / 50.0, rate=50.0, seed=1)
    msgs = sorted([Measurement(t, "strings", dict(d)) for t, d in sim.strings] +
                  [Measurement(t, "joints", dict(d)) for t, d in sim.joints],
                  key=lambda m: (m.t_ns, m.kind != "strings"))
    truth = {int(t): T[:3, 3] for t, T in zip(sim.string_times, sim.truth_tip)}
    clock = time.process_time

    def rms(res) -> float:
        e = [robot.tip(x[: res.n_q])[:3, 3] - truth[t] for t, x in zip(res.t_ns, res.means)]
        return float(np.sqrt(np.mean(np.sum(np.square(e), axis=1))))

    def timed(fn, ms):
        t0 = clock()
        res = fn(robot, ms)
        return len(ms) / (clock() - t0), res

    def per_sample(robot, ms):
        joints = [m for m in ms if m.kind == "joints"]
        strings = strings_of(ms)
        partner = nearest_indices([m.t_ns for m in joints], [m.t_ns for m in strings]).tolist()
        x = None
        for i, m in enumerate(strings):
            x = solve_shape(robot, {**joints[partner[i]].readings, **m.readings}, x0=x).state
        return None

    run_static(robot, msgs[:200])  # compile and warm the caches
    run_tracker(robot, msgs[:200])
    few = msgs[: max(2, len(msgs) // 8)]
    best: dict[str, tuple[float, object]] = {}
    for _ in range(3):  # alternating, so that both see the same load
        for name, fn, ms in (("track", run_tracker, msgs), ("static", run_static, msgs),
                             ("per_sample", per_sample, few)):
            rate, res = timed(fn, ms)
            if name not in best or rate > best[name][0]:
                best[name] = (rate, res)
    tr, st, ps = best["track"][0], best["static"][0], best["per_sample"][0]
    g = "static"
    return [
        row("static.track", g, f"track's estimator (run_tracker), {len(msgs)} messages", tr, "msg/s", None,
            f"tip RMS {rms(best['track'][1]) * 1e3:.2f} mm"),
        row("static.batched", g, "static's estimator (run_static: the batched solve)", st, "msg/s", None,
            f"tip RMS {rms(best['static'][1]) * 1e3:.2f} mm"),
        row("static.per_sample", g, f"  the same solve one sample at a time (warm-started), {len(few)} messages", ps,
            "msg/s"),
        row("static.ratio_track", g, "static / track (messages per second)", st / tr, "x", ">= 1"),
        row("static.ratio_per_sample", g, "batched / per-sample (messages per second)", st / ps, "x"),
    ]


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    emit(measure(int(args[0]) if args else 2000), "static against track on the default robot (best of 3, CPU time)")
