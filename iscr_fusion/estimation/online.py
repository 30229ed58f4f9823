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

* *The smoothed stream* (optional, ``track --lag S``, ``ros --lag S``, ``smooth --window S``): a
  fixed-lag smoother (:class:`LagSmoother`, :class:`~iscr_fusion.estimation.smoother.FixedLagSmoother`)
  gets every message :meth:`feed` fused (without the readings the gate rejected) and every final
  EKF estimate (its initial values); :meth:`smoothed` runs it once the EKF's estimate is out, and
  :meth:`run` yields its :class:`SmoothedState` s among the EKF's estimates as they leave its
  window.  A live session can run it in a thread of its own (:class:`SmoothingThread`) and
  shorten its window when it cannot keep up (:class:`LagBudget`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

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


@dataclass
class SmoothedState:
    """One fixed-lag smoothed estimate: ``t_ns`` (its measurement's stamp), ``mean``, ``cov`` (its
    marginal covariance); ``smoothed``: it is the smoothed stream beside an EKF (its own topics),
    not the only stream of a run (``smooth --window``)."""

    t_ns: int
    mean: Array
    cov: Array
    smoothed: bool = True


class LagSmoother(Protocol):
    """What the session needs of the fixed-lag smoother beside its EKF
    (:class:`~iscr_fusion.estimation.smoother.FixedLagSmoother`): it takes the EKF's final estimates
    as initial values and the same messages, and gives smoothed estimates (``t_ns``, ``mean``,
    ``cov``) as they leave its window."""

    window_s: float
    busy_s: float
    n_estimates: int

    def initial(self, t_ns: int, mean: Array) -> None: ...

    def add(self, m: Measurement) -> list[SmoothedState]: ...

    def finish(self) -> list[SmoothedState]: ...

    def reset(self) -> None: ...

    def set_window(self, window_s: float) -> None: ...


@dataclass(frozen=True)
class LagBudget:
    """When a live session's smoother cannot keep up (:meth:`OnlineSession.smoothed`).

    The smoother's time per message and the interval between messages (wall clock) are averaged
    exponentially (weight ``alpha``); once ``settle`` messages have passed since the last change,
    a smoother time above ``share`` of the interval halves the window, down to ``min_window_s``
    (it does not grow back: a session that could not keep up once is not trusted to again).
    """

    share: float = 0.5
    alpha: float = 0.05
    settle: int = 100
    min_window_s: float = 0.02


class OnlineSession:
    """The online EKF over a stream of measurements (see the module docstring).

    Parameters
    ----------
    robot : the robot description.
    params : the tracker's settings (:class:`~iscr_fusion.estimation.tracker.TrackerParams`).
    keep : hold every estimate in :attr:`result` (else only counts and a NIS tally).
    method : the name of :attr:`result`.
    smoother : a fixed-lag smoother run beside the EKF on the same messages (:class:`LagSmoother`):
        :meth:`feed` only queues each message for it, without the readings the EKF's gate rejected
        (the same gating), and never a refused one; :meth:`smoothed` runs it (after the caller has
        the EKF's estimate out), :meth:`end_smoothing` ends it.
    budget : with a smoother, shorten its window when it cannot keep up (:class:`LagBudget`; a live
        session: replays leave it None, so that their smoothed stream does not depend on the clock).
    """

    def __init__(self, robot: Robot, params: TrackerParams | None = None, *, keep: bool = True,
                 method: str = "ekf", smoother: LagSmoother | None = None, budget: LagBudget | None = None) -> None:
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
        self.smoother = smoother
        self.budget = budget
        self.lag_changes: list[str] = []
        """Each shortening of the smoother's window, as a line (the summary's, ``/diagnostics``')."""
        self._inbox: list[Measurement] = []
        self.lock = threading.Lock()
        """Held while the smoother runs (:meth:`smoothed`, :meth:`end_smoothing`, :meth:`restart`):
        a :class:`SmoothingThread` runs it beside the thread that feeds the EKF."""
        self._cost = self._interval = 0.0
        self._since_change = 0
        self._last_arrival: float | None = None
        self._window0 = smoother.window_s if smoother is not None else 0.0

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
        if self.smoother is not None and not est.refused:
            # what the EKF's gate rejected and the sensors it isolated, the smoother never sees
            left_out = set(est.rejected) | set(self.tracker.faults.isolated)
            self._inbox.append(m if not left_out & m.readings.keys() else
                               Measurement(m.t_ns, m.kind, {k: v for k, v in m.readings.items()
                                                            if k not in left_out}))
            if self.budget is not None:
                if self._last_arrival is not None:
                    a = self.budget.alpha
                    self._interval += a * ((t0 - self._last_arrival) - self._interval)
                self._last_arrival = t0
        self.busy_s += time.perf_counter() - t0
        return Fed(final, est)

    def smoothed(self) -> list[SmoothedState]:
        """Run the smoother over the messages fed since the last call: the smoothed estimates that
        left its window (``t_ns``, ``mean``, ``cov``), oldest first (none without a smoother).

        With a :class:`LagBudget`, the smoother's time per message is compared with the interval
        between messages, and the window halved when it cannot keep up (:attr:`lag_changes`)."""
        sm = self.smoother
        if sm is None or not self._inbox:
            return []
        with self.lock:
            inbox, self._inbox = self._inbox, []  # (a message fed meanwhile goes to the new inbox)
            c0 = time.perf_counter()
            out: list[SmoothedState] = []
            for m in inbox:
                out += sm.add(m)
            if self.budget is not None and inbox:
                self._adapt((time.perf_counter() - c0) / len(inbox), len(inbox))
        return out

    def _adapt(self, cost: float, n: int) -> None:
        """Average the smoother's cost per message; halve the window when it exceeds the budget."""
        b = self.budget
        sm = self.smoother
        assert b is not None and sm is not None
        self._cost += b.alpha * (cost - self._cost)
        self._since_change += n
        if (self._since_change >= b.settle and self._interval > 0 and self._cost > b.share * self._interval
                and sm.window_s > b.min_window_s):
            new = max(sm.window_s / 2, b.min_window_s)
            self.lag_changes.append(f"window {sm.window_s:g} s -> {new:g} s: smoothing took {self._cost * 1e3:.2f} ms "
                                    f"per message, the messages came every {self._interval * 1e3:.2f} ms")
            sm.set_window(new)
            self._since_change = 0

    def end_smoothing(self) -> list[SmoothedState]:
        """The end of the stream (after :meth:`flush`): the smoother's remaining estimates."""
        if self.smoother is None:
            return []
        out = self.smoothed()
        with self.lock:
            return out + self.smoother.finish()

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
        if self.smoother is not None:
            self.smoother.initial(m.t_ns, mean)
        return dataclasses.replace(est, t_ns=m.t_ns, mean=mean, cov=cov)

    def restart(self) -> None:
        """Restart the tracker from its prior; the pending estimate is dropped (a transport that
        failed, or a recording that started again)."""
        self.tracker.reset()
        self._pending = None
        if self.smoother is not None:
            with self.lock:
                self._inbox = []
                self.smoother.reset()

    def run(self, measurements: Iterable[Measurement], progress: Callable[[int, int], None] | None = None,
            total: int = 0) -> Iterator[TrackEstimate | SmoothedState]:
        """The one loop: feed every message, yield each estimate as soon as it is final, flush at the
        end and :meth:`finish`.  ``progress(done, total)`` is called every :data:`PROGRESS_EVERY`
        messages and at the end.  Nothing is held but what ``keep`` asks for."""
        done = 0
        for m in measurements:
            final = self.feed(m).final
            if final is not None:
                yield final
            if self.smoother is not None:
                yield from self.smoothed()
            if progress is not None and done % PROGRESS_EVERY == 0:
                progress(done + 1, max(total, done + 1))
            done += 1
        last = self.flush()
        if progress is not None and done:
            progress(done, max(total, done))
        rest = self.end_smoothing()
        self.finish()
        if last is not None:
            yield last
        yield from rest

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
        sm = self.smoother
        if sm is not None:
            msgs = max(tr.counts["updates"] + tr.counts["refused"], 1)
            res.info["fixed-lag smoother"] = (
                f"{sm.n_estimates} smoothed estimates beside the EKF's {res.estimate_count}, lag {self._window0:g} s; "
                f"{sm.busy_s:.2f} s smoothing beside the EKF's {self.busy_s:.2f} s "
                f"({1e3 * sm.busy_s / msgs:.2f} ms against {1e3 * self.busy_s / msgs:.2f} ms per update)")
            res.info["fixed-lag window"] = ("; ".join(self.lag_changes) if self.lag_changes
                                            else f"{sm.window_s:g} s throughout")
        res.info |= tr.faults.info()  # the isolated sensors, by name
        return res


class SmoothingThread:
    """Runs a session's smoother (:meth:`OnlineSession.smoothed`) in a thread of its own, so that the
    thread feeding the EKF (a ROS node's callbacks) never waits for it: :meth:`notify` after
    :meth:`OnlineSession.feed` wakes it; ``deliver`` gets each batch of smoothed estimates (in the
    smoothing thread); :meth:`stop` ends it (then :meth:`OnlineSession.end_smoothing`).

    The smoother holds the GIL while its Python factors run, so the interpreter's switch interval
    (``switch_s``, set process-wide while the thread runs) bounds how long the feeding thread can
    wait for it."""

    def __init__(self, session: OnlineSession, deliver: Callable[[list[SmoothedState]], None],
                 switch_s: float = 5e-4) -> None:
        import sys
        self.session = session
        self.deliver = deliver
        self.failed: BaseException | None = None
        self._wake = threading.Event()
        self._stop = False
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(switch_s)
        self._thread = threading.Thread(target=self._run, name="iscr-fusion smoother", daemon=True)
        self._thread.start()

    def notify(self) -> None:
        """New messages were fed: smooth them."""
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stop:
                return
            try:
                out = self.session.smoothed()
                if out:
                    self.deliver(out)
            except Exception as exc:  # reported by the owner (which restarts the session)
                self.failed = exc

    def stop(self) -> None:
        """End the thread (what it has not smoothed yet stays queued in the session)."""
        import sys
        self._stop = True
        self._wake.set()
        self._thread.join()
        sys.setswitchinterval(self._old_switch)
