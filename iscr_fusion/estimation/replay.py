"""Running the estimators over a sequence of :class:`~iscr_fusion.estimation.types.Measurement` s.

:func:`run_tracker` replays messages through the EKF (an
:class:`~iscr_fusion.estimation.online.OnlineSession`, the one online loop, which streamed runs
use directly) and :func:`run_static` solves every strings message on its own (the seed's
baseline); both give a :class:`~iscr_fusion.estimation.types.RunResult` with one estimate per
strings message.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from ..kinematics.robot import Robot
from .faults import FaultConfig, SensorFaultMonitor
from .models import SensorSuite, StateLayout
from .online import OnlineSession
from .static import solve_shapes
from .tracker import TrackerParams
from .types import Measurement, RunResult, nearest_indices

CHUNK = 2048
"""Samples handed to :func:`~iscr_fusion.estimation.static.solve_shapes` at a time (progress between)."""


def run_tracker(robot: Robot, measurements: Sequence[Measurement], params: TrackerParams | None = None,
                progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Replay messages through the EKF (:class:`~iscr_fusion.estimation.tracker.Tracker` with
    ``params``) and hold the run: one estimate per strings message (the
    :class:`~iscr_fusion.estimation.online.OnlineSession` rule for messages that share a stamp)."""
    session = OnlineSession(robot, params)
    for _ in session.run(measurements, progress, len(measurements)):
        pass
    return session.result


def run_static(robot: Robot, measurements: Sequence[Measurement], prior: bool = True,
               progress: Callable[[int, int], None] | None = None,
               faults: FaultConfig | None = None) -> RunResult:
    """The seed's baseline: a per-sample Gauss–Newton solve of ``l(c) = l*`` (:func:`solve_shapes`).

    Each strings message is solved with the joints message nearest in time (encoders and tendons;
    :func:`~iscr_fusion.estimation.types.nearest_indices`) and the prior; no motion model links
    the samples, so they are solved in batches (:func:`solve_shapes` with ``warm``: one in
    :data:`~iscr_fusion.estimation.static.STRIDE` from the straight shape, the others from the
    solution of the one before them).
    Sensors found stuck or at their geometric bound (:mod:`~iscr_fusion.estimation.faults`, the
    tests that need no estimate, run over the messages in order) are left out of the samples
    they are isolated in, and named in ``info``.
    """
    layout = StateLayout(robot)
    out = RunResult("static", [], [], [], layout.n_q, layout.names)  # q and the strains (the outputs stretch)
    t0 = time.perf_counter()
    monitor = SensorFaultMonitor(SensorSuite(layout), faults if faults is not None else FaultConfig())
    joints: list[Measurement] = []
    strings: list[Measurement] = []
    isolated: list[frozenset[str]] = []
    for m in measurements:
        monitor.observe(m.t_ns, m.readings)
        if m.kind == "joints":
            joints.append(m)
        else:
            strings.append(m)
            isolated.append(frozenset(monitor.isolated))
    partner = nearest_indices([m.t_ns for m in joints], [m.t_ns for m in strings]).tolist()
    n = len(strings)
    samples = []
    left_out = 0
    for i, m in enumerate(strings):
        r = {**(joints[partner[i]].readings if joints else {}), **m.readings}
        if isolated[i]:
            kept = {k: v for k, v in r.items() if k not in isolated[i]}
            left_out += len(r) - len(kept)
            r = kept
        samples.append(r)
    iters = 0
    for c0 in range(0, n, CHUNK):
        for m, sol in zip(strings[c0:c0 + CHUNK], solve_shapes(robot, samples[c0:c0 + CHUNK], prior=prior, warm=True)):
            iters += sol.iterations
            out.t_ns.append(m.t_ns)
            out.means.append(sol.state)
            out.covs.append(sol.state_cov)
            w = sol.whitened_residual
            out.nis.append((float(w @ w), len(w)))
        if progress:
            progress(min(c0 + CHUNK, n), n)
    out.elapsed_s = time.perf_counter() - t0
    out.info = {"Gauss-Newton iterations": f"{iters / max(len(out.t_ns), 1):.1f} per sample"}
    if left_out:
        out.counts["isolated"] = left_out
    out.info |= monitor.info()
    return out
