"""One online session: the EKF, its estimate rule, its health monitor and its warning policy, in one loop.

Every online use of the tracker feeds an :class:`OnlineSession` measurements and reads estimates
out of it: ``track``'s replay (:func:`~iscr_fusion.estimation.replay.run_tracker` and the streamed
:meth:`OnlineSession.run` behind ``track BAG``), the UDP receiver
(:meth:`~iscr_fusion.io.udp.LiveReceiver.run`, which only receives and decodes), the ROS node
(:class:`~iscr_fusion.ros.node.EstimatorNode`) and the streamed smoother's EKF initialisation
(:meth:`~iscr_fusion.estimation.smoother.Smoother.smooth_stream`,
:meth:`~iscr_fusion.estimation.smoother.Smoother.initial_means`).  What it owns:

* *The estimator*: a :class:`~iscr_fusion.estimation.tracker.Tracker` built from
  :class:`~iscr_fusion.estimation.tracker.TrackerParams`, with its
  :class:`~iscr_fusion.estimation.health.HealthMonitor` (run after every message by
  :meth:`~iscr_fusion.estimation.tracker.Tracker.fuse`).
* *The estimate rule*: one estimate per strings message.  The estimate of a strings message
  stamped ``t`` is the tracker's state after *every* message stamped ``t`` (e.g. a joints
  message with the same stamp), so it becomes final when a message with another stamp arrives
  (:meth:`feed` returns it) or at :meth:`flush`.  A refused (older) message makes none.
* *The warning policy*: a message older than the last one is refused by the tracker and counted
  (``counts["refused"]``, :attr:`~iscr_fusion.estimation.tracker.TrackEstimate.refused`), not
  warned about (the tracker's :class:`~iscr_fusion.estimation.tracker.OlderMessageWarning` is for
  direct use of a ``Tracker``).  No warnings filter is installed: every other warning (numpy's
  overflow or invalid value, ...) reaches the caller, also while a consumer of :meth:`run` runs.
* *The record*: :attr:`result`, a :class:`~iscr_fusion.estimation.types.RunResult`.  With
  ``keep=True`` it holds every estimate; with ``keep=False`` nothing but counts and a
  :class:`~iscr_fusion.estimation.types.NisTally` (bounded memory: a stream, a node running for
  hours).  :meth:`finish` writes the counts, the time spent in the tracker and the health,
  sensor-fault and adaptive-noise summaries into it.

:meth:`feed` is the one place every measurement passes, once: what later runs beside the EKF on the
same measurements (a fixed-lag smoother stream, per-sensor fault isolation) belongs there, and
a transport's own checks (of the sender) before it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from .._typing import Array
from ..kinematics.robot import Robot
from .models import as_reading
from .tracker import Tracker, TrackerParams, TrackEstimate
from .types import Measurement, NisTally, RunResult

PROGRESS_EVERY = 200
"""Messages between two progress callbacks of :meth:`OnlineSession.run`."""


@dataclass(frozen=True)
class Fed:
    """What feeding one message gave.

    final : the estimate this message made final (that of the previous strings message, when this
        message has another stamp), or None.
    estimate : the tracker's estimate right after this message (``refused`` when it was older than
        the last one).
    """

    final: TrackEstimate | None
    estimate: TrackEstimate


class OnlineSession:
    """The online EKF over a stream of measurements (see the module docstring).

    Parameters
    ----------
    robot : the robot description.
    params : the tracker's settings (:class:`~iscr_fusion.estimation.tracker.TrackerParams`).
    keep : hold every estimate in :attr:`result` (else only counts and a NIS tally).
    method : the name of :attr:`result`.
    """

    def __init__(self, robot: Robot, params: TrackerParams | None = None, *, keep: bool = True,
                 method: str = "ekf") -> None:
        self.tracker = Tracker(robot, params)
        layout = self.tracker.layout
        self.keep = keep
        self.result = RunResult(method, [], [], [], layout.n_q, list(layout.names))
        if not keep:
            self.result.nis_tally = NisTally()
            self.result.n_estimates = 0
        self._pending: tuple[Measurement, TrackEstimate] | None = None
        self.busy_s = 0.0
        """Seconds spent in :meth:`feed` and :meth:`flush` (the tracker's own time)."""

    @property
    def pending_stamp(self) -> int | None:
        """The stamp of the strings estimate not final yet (None when there is none)."""
        return None if self._pending is None else self._pending[0].t_ns

    def feed(self, m: Measurement) -> Fed:
        """Fuse one message: the estimate it made final (if any) and the tracker's estimate after it."""
        t0 = time.perf_counter()
        final = self._take() if self._pending is not None and m.t_ns != self._pending[0].t_ns else None
        est = self.tracker.fuse(m, warn=False)
        if est.nis is not None:
            res = self.result
            if self.keep:
                res.nis.append((est.nis, est.nis_dof))
            else:
                assert res.nis_tally is not None
                res.nis_tally.add(est.nis, est.nis_dof)
        if m.kind == "strings" and not est.refused:
            self._pending = (m, est)
        self.busy_s += time.perf_counter() - t0
        return Fed(final, est)

    def flush(self) -> TrackEstimate | None:
        """Make the pending strings estimate final now (at the end of a stream, or when a transport
        knows no message with its stamp can come): it is recorded and returned (None without one)."""
        if self._pending is None:
            return None
        t0 = time.perf_counter()
        est = self._take()
        self.busy_s += time.perf_counter() - t0
        return est

    def _take(self) -> TrackEstimate:
        """Record the pending strings estimate with the tracker's state now, and clear it."""
        assert self._pending is not None
        m, est = self._pending
        self._pending = None
        ekf = self.tracker.ekf
        mean: Array = np.array(ekf.x, dtype=float)
        cov: Array = np.array(ekf.P, dtype=float)
        res = self.result
        if self.keep:
            res.t_ns.append(m.t_ns)
            res.means.append(mean)
            res.covs.append(cov)
            res.rejected.append(est.rejected)
            res.innovations.append(est.innovations)
            res.predicted.append(est.predicted)
            res.measured.append({k: v for k, v in m.readings.items() if math.isfinite(as_reading(v))})
        else:
            res.n_estimates = (res.n_estimates or 0) + 1
        return dataclasses.replace(est, t_ns=m.t_ns, mean=mean, cov=cov)

    def restart(self) -> None:
        """Restart the tracker from its prior; the pending estimate is dropped (a transport that
        failed, or a recording that started again)."""
        self.tracker.reset()
        self._pending = None

    def run(self, measurements: Iterable[Measurement], progress: Callable[[int, int], None] | None = None,
            total: int = 0) -> Iterator[TrackEstimate]:
        """The one loop: feed every message, yield each estimate as soon as it is final, flush at the
        end and :meth:`finish`.  ``progress(done, total)`` is called every :data:`PROGRESS_EVERY`
        messages and at the end.  Nothing is held but what ``keep`` asks for."""
        done = 0
        for m in measurements:
            final = self.feed(m).final
            if final is not None:
                yield final
            if progress is not None and done % PROGRESS_EVERY == 0:
                progress(done + 1, max(total, done + 1))
            done += 1
        last = self.flush()
        if progress is not None and done:
            progress(done, max(total, done))
        self.finish()
        if last is not None:
            yield last

    def finish(self) -> RunResult:
        """:attr:`result` with the tracker's counts, its time (``elapsed_s``), and the adaptive noise's
        and the health monitor's summaries in ``info``."""
        tr = self.tracker
        res = self.result
        res.counts = dict(tr.counts)
        res.elapsed_s = self.busy_s
        if tr.adaptive is not None:
            res.info["adaptive process noise (last scales)"] = tr.adaptive.summary()
        res.info |= tr.health.info()
        res.info |= tr.faults.info()  # the isolated sensors, by name
        return res
