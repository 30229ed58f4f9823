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
from .models import StateLayout
from .online import PROGRESS_EVERY, OnlineSession
from .static import solve_shape
from .tracker import TrackerParams
from .types import Measurement, RunResult, nearest_indices, strings_of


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
               progress: Callable[[int, int], None] | None = None) -> RunResult:
    """The seed's baseline: a per-sample Gauss–Newton solve of ``l(c) = l*`` (:func:`solve_shape`).

    Each strings message is solved with the joints message nearest in time (encoders and tendons;
    :func:`~iscr_fusion.estimation.types.nearest_indices`) and the prior, warm-started from the
    previous solution; no motion model links the samples.
    """
    layout = StateLayout(robot)
    out = RunResult("static", [], [], [], layout.n_q, layout.names)  # q and the strains (the outputs stretch)
    t0 = time.perf_counter()
    joints = [m for m in measurements if m.kind == "joints"]
    strings = strings_of(measurements)
    partner = nearest_indices([m.t_ns for m in joints], [m.t_ns for m in strings]).tolist()
    x = None
    n = len(strings)
    iters = 0
    for i, m in enumerate(strings):
        latest = joints[partner[i]].readings if joints else {}
        sol = solve_shape(robot, {**latest, **m.readings}, prior=prior, x0=x)
        x = sol.state
        iters += sol.iterations
        out.t_ns.append(m.t_ns)
        out.means.append(sol.state)
        out.covs.append(sol.state_cov)
        w = sol.whitened_residual
        out.nis.append((float(w @ w), len(w)))
        if progress and (i % PROGRESS_EVERY == 0 or i == n - 1):
            progress(i + 1, n)
    out.elapsed_s = time.perf_counter() - t0
    out.info = {"Gauss-Newton iterations": f"{iters / max(len(out.t_ns), 1):.1f} per sample"}
    return out
