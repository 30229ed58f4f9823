"""Running the estimators over a sequence of :class:`~iscr_fusion.estimation.types.Measurement` s.

:func:`run_tracker` replays messages through the EKF (:class:`~iscr_fusion.estimation.tracker.Tracker`)
and :func:`run_static` solves every strings message on its own (the seed's baseline); both give
a :class:`~iscr_fusion.estimation.types.RunResult` with one estimate per strings message.  Bag
replay, live UDP input and the ROS node record estimates with the same :class:`EstimateRecorder`;
:func:`track_stream` is the EKF replay as a generator (one pass, nothing held).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence

import numpy as np

from .._typing import Array
from ..conventions import DEFAULT_GATE
from ..kinematics.robot import Robot
from .health import HealthConfig
from .models import StateLayout, as_reading
from .static import solve_shape
from .tracker import Tracker, TrackEstimate
from .types import Measurement, NisTally, RunResult, nearest_index, strings_of

PROGRESS_EVERY = 200
"""Messages between two progress callbacks."""


class EstimateRecorder:
    """Collects one estimate per strings message into a :class:`RunResult`.

    The estimate recorded for a strings message at time ``t`` is the tracker's state after every
    message stamped ``t`` (e.g. a joints message with the same stamp), so it is taken when the
    next message with another stamp arrives, or at :meth:`flush`.  Bag replay, live UDP input and
    the ROS node use this same rule.  With ``keep=False`` nothing is held: :meth:`before` and
    :meth:`flush` return each estimate as it becomes final, ``out`` keeps only counts and a
    :class:`~iscr_fusion.estimation.types.NisTally` (a stream of any length in constant memory).
    """

    def __init__(self, out: RunResult, tracker: Tracker, keep: bool = True) -> None:
        self.out = out
        self.tracker = tracker
        self.keep = keep
        self.pending: tuple[Measurement, TrackEstimate] | None = None
        if not keep:
            out.nis_tally = out.nis_tally or NisTally()
            out.n_estimates = out.n_estimates or 0

    def before(self, t_ns: int) -> TrackEstimate | None:
        """Call before fusing a message stamped ``t_ns``; returns the estimate this made final, if any."""
        if self.pending is not None and t_ns != self.pending[0].t_ns:
            return self.flush()
        return None

    def after(self, m: Measurement, est: TrackEstimate) -> None:
        """Call after fusing message ``m`` (its estimate ``est``)."""
        if est.nis is not None:
            if self.keep:
                self.out.nis.append((est.nis, est.nis_dof))
            else:
                assert self.out.nis_tally is not None
                self.out.nis_tally.add(est.nis, est.nis_dof)
        if m.kind == "strings" and not est.refused:
            self.pending = (m, est)

    def flush(self) -> TrackEstimate | None:
        """Record the pending strings estimate, if any, and return it (with the tracker's state now)."""
        if self.pending is None:
            return None
        ms, es = self.pending
        o = self.out
        mean: Array = np.array(self.tracker.ekf.x, dtype=float)
        cov: Array = np.array(self.tracker.ekf.P, dtype=float)
        if self.keep:
            o.t_ns.append(ms.t_ns)
            o.means.append(mean)
            o.covs.append(cov)
            o.rejected.append(es.rejected)
            o.innovations.append(es.innovations)
            o.predicted.append(es.predicted)
            o.measured.append({k: v for k, v in ms.readings.items() if math.isfinite(as_reading(v))})
        else:
            o.n_estimates = (o.n_estimates or 0) + 1
        self.pending = None
        return TrackEstimate(ms.t_ns, mean, cov, es.robot, es.n_q, es.nis, es.nis_dof, es.rejected, es.skipped,
                             False, es.innovations, es.predicted, es.strain)


def track_stream(tracker: Tracker, measurements: Iterable[Measurement], out: RunResult,
                 progress: Callable[[int, int], None] | None = None, total: int = 0) -> Iterator[TrackEstimate]:
    """Replay messages through ``tracker`` lazily: one :class:`TrackEstimate` per strings message
    (the :class:`EstimateRecorder` rule), yielded as soon as it is final, nothing held.

    ``out`` receives the counts, a :class:`~iscr_fusion.estimation.types.NisTally` and, in
    ``elapsed_s``, the time spent in the tracker alone (reading and writing around it excluded).
    ``progress(done, total)`` is called every :data:`PROGRESS_EVERY` messages.
    """
    recorder = EstimateRecorder(out, tracker, keep=False)
    clock = time.perf_counter
    busy = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, m in enumerate(measurements):
            t0 = clock()
            done = recorder.before(m.t_ns)
            recorder.after(m, tracker.fuse(m))
            busy += clock() - t0
            if done is not None:
                yield done
            if progress and i % PROGRESS_EVERY == 0:
                progress(i + 1, max(total, i + 1))
            out.elapsed_s = busy
    done = recorder.flush()
    out.counts = dict(tracker.counts)
    if done is not None:
        yield done


def run_tracker(robot: Robot, measurements: Sequence[Measurement], motion: str = "random_walk",
                gate: float | None = DEFAULT_GATE, iterations: int = 1, tendon_bias: bool = False,
                progress: Callable[[int, int], None] | None = None, adaptive: bool = False,
                health: HealthConfig | None = None) -> RunResult:
    """Replay messages through a :class:`Tracker`; one estimate per strings message
    (see :class:`EstimateRecorder` for messages that share a stamp); ``health`` configures its
    :class:`~iscr_fusion.estimation.health.HealthMonitor`."""
    tr = Tracker(robot, motion=motion, tendon_bias=tendon_bias, gate=gate, iterations=iterations, adaptive=adaptive)
    if health is not None:
        tr.health.config = health
    out = RunResult("ekf", [], [], [], tr.layout.n_q, tr.layout.names)
    recorder = EstimateRecorder(out, tr)
    t0 = time.perf_counter()
    n = len(measurements)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, m in enumerate(measurements):
            recorder.before(m.t_ns)
            recorder.after(m, tr.fuse(m))
            if progress and (i % PROGRESS_EVERY == 0 or i == n - 1):
                progress(i + 1, n)
    recorder.flush()
    out.elapsed_s = time.perf_counter() - t0
    out.counts = dict(tr.counts)
    if tr.adaptive is not None:
        out.info["adaptive process noise (last scales)"] = tr.adaptive.summary()
    out.info |= tr.health.info()
    return out


def run_static(robot: Robot, measurements: Sequence[Measurement], prior: bool = True,
               progress: Callable[[int, int], None] | None = None) -> RunResult:
    """The seed's baseline: a per-sample Gauss–Newton solve of ``l(c) = l*`` (:func:`solve_shape`).

    Each strings message is solved with the joints message nearest in time (encoders and tendons;
    :func:`~iscr_fusion.estimation.types.nearest_index`) and the prior, warm-started from the
    previous solution; no motion model links the samples.
    """
    layout = StateLayout(robot)
    out = RunResult("static", [], [], [], layout.n_q, layout.names)  # q and the strains (the outputs stretch)
    t0 = time.perf_counter()
    joints = [m for m in measurements if m.kind == "joints"]
    tj = np.array([m.t_ns for m in joints], dtype=np.int64)
    x = None
    strings = strings_of(measurements)
    n = len(strings)
    iters = 0
    for i, m in enumerate(strings):
        latest = joints[nearest_index(tj, m.t_ns)].readings if len(tj) else {}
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
