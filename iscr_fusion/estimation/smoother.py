"""Offline smoothing of whole recordings with a gtsam factor graph (``iscr-fusion smooth``).

Graph: one state ``X(k)`` (the estimation state of :class:`~iscr_fusion.estimation.models.StateLayout`)
per strings message; a prior on ``X(0)``; a process factor between consecutive states (noise
scaled by their time step); per strings message one string factor per segment; each joints
message attached to the *nearest* state in time
(:func:`~iscr_fusion.estimation.types.nearest_index`) as one tendon factor per segment and one
encoder factor.  All measurement factors share the EKF's models.

The batch smoother (:meth:`Smoother.smooth`) linearises every state in one vectorised model call
per iteration (:mod:`iscr_fusion.estimation.batch_graph`) and hands gtsam the linear system
(a ``GaussianFactorGraph`` of one ``JacobianFactor`` per state and per process link), which
gtsam solves and whose marginal covariances it gives; Gauss–Newton with Levenberg–Marquardt
damping is driven from Python (:mod:`iscr_fusion.estimation.optimizer`); the initial values
are an EKF pass over the same messages.  Both forms of the graph, batched and of :mod:`factors`
(``gtsam.CustomFactor`` s, :meth:`Smoother.state_factors`), evaluate the same whitened rows
(:mod:`iscr_fusion.estimation.factor_rows`) and give the same answer (tested).

For recordings too long for one batch, ``window_s`` selects gtsam's
``IncrementalFixedLagSmoother`` over those factors (:class:`FixedLagSmoother`, fed one message at
a time): each state's estimate is taken when it is about to leave the window (a fixed-lag
smoothed estimate), and the rest at the end; :meth:`Smoother.smooth_stream` does it in one pass
over a stream of messages, as the smoothed stream of an
:class:`~iscr_fusion.estimation.online.OnlineSession` (the same one ``track --lag`` runs beside its
EKF, so the two give the same estimates).

Faulty sensors: the EKF pass (the initial values) runs the per-sensor fault detection of
:mod:`~iscr_fusion.estimation.faults`; the readings of a sensor it isolated are left out of the
graph over the periods it was isolated (the fixed-lag smoother: while the EKF beside it isolates
it), and the sensors are named in ``info``.

With the constant-velocity model, a direction the readings do not see to first order gets the
conditioning prior at every state (:func:`~iscr_fusion.estimation.weak.conditioning_directions`),
decided from the sensors that report: in the whole recording (batch), in the stream's first
``window_s`` seconds (fixed lag, :meth:`Smoother.stream_conditioning`).

A :class:`Smoother` holds only its configuration: everything a recording decides (its states,
attached readings, conditioning prior, how its marginals were computed) is computed per call and
reported in the result's ``info``.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

import gtsam
import numpy as np

import factors

from .._typing import Array
from ..conventions import SMOOTHER_MAX_ITERATIONS as MAX_ITERATIONS
from ..errors import EstimationError
from ..kinematics.robot import Robot
from .batch_graph import LINEARIZE_CHUNK, BatchProblem
from .batch_graph import X as X
from .chain import chain_marginals
from .faults import masked
from .models import SensorSuite, StateLayout, as_reading
from .online import OnlineSession, SmoothedState
from .optimizer import RELATIVE_TOL, levenberg_marquardt
from .propagate import symmetrize
from .tracker import TrackerParams
from .types import Measurement, RunResult, attach_nearest, check_increasing, strings_of
from .weak import Conditioning, conditioning_directions, indeterminate_message

PROGRESS_EVERY = 100
"""States between two progress callbacks of the fixed-lag smoother."""
RELINEARIZE_THRESHOLD = 1e-3
"""ISAM2 relinearisation threshold of the fixed-lag smoother [state units]."""
RELINEARIZE_SKIP = 10
"""ISAM2 checks which states to relinearise every this many updates (``relinearizeSkip``).  Every
update relinearised the window's factors when it was 1 (each new state moves them all); at 10 the
fixed-lag smoother costs about a quarter and its estimates stay within 1e-3 of the converged
window's (``BatchFixedLagSmoother``; ``benchmarks/bench_lag.py``)."""


class Smoother:
    """Factor-graph smoother (see the module docstring).

    Parameters
    ----------
    robot : the description.  motion : ``random_walk`` or ``constant_velocity``.
    tendon_bias : estimate tendon biases.  robust : None, ``huber`` or ``cauchy``.
    max_iterations : Gauss–Newton iterations.  tol : relative cost decrease for convergence.
    """

    def __init__(self, robot: Robot, motion: str = "random_walk", tendon_bias: bool = False,
                 robust: str | None = None, max_iterations: int = MAX_ITERATIONS, tol: float = RELATIVE_TOL) -> None:
        self.robot = robot
        self.layout = StateLayout(robot, motion, tendon_bias)
        self.suite = SensorSuite(self.layout)
        self.robust = robust
        self.max_iterations = max_iterations
        self.tol = tol
        self.motion = motion
        self.tendon_bias = tendon_bias

    # ------------------------------------------------------------------ graph
    def attach(self, measurements: Sequence[Measurement]) -> tuple[list[int], list[list[dict[str, float]]]]:
        """State times (the strings messages) and, per state, the readings attached to it."""
        strings = strings_of(measurements)
        times = [m.t_ns for m in strings]
        check_increasing(times)
        attached: list[list[dict[str, float]]] = [[m.readings] for m in strings]
        attach_nearest(times, (m for m in measurements if m.kind == "joints"), attached)
        return times, attached

    def state_factors(self, k: int, times: Sequence[int] | Mapping[int, int], readings: list[dict[str, float]],
                      conditioning: Conditioning | None = None) -> tuple[list[Any], list[int]]:
        """The factors that state ``k`` brings: the prior (``k = 0``) or the process factor from
        state ``k - 1``, the conditioning prior (when there is one), then its measurement factors;
        and the dof of each factor after the first (0 for the conditioning prior)."""
        fs: list[Any] = [factors.prior_factor(self.layout, X(0)) if k == 0 else
                         factors.process_factor(self.layout, X(k - 1), X(k), (times[k] - times[k - 1]) * 1e-9)]
        dofs: list[int] = []
        if conditioning is not None:
            fs.append(factors.conditioning_factor(X(k), conditioning))
            dofs.append(0)
        for r in readings:
            for model, names, z in self.suite.split(r).groups:
                fs.append(factors.measurement_factor(model, X(k), names, z, self.robust))
                dofs.append(len(names))
        return fs, dofs

    def batch_problem(self, measurements: Sequence[Measurement]) -> BatchProblem:
        """The whole recording's problem in batched form: its states, attached readings and
        conditioning prior (:func:`~iscr_fusion.estimation.weak.conditioning_directions`)."""
        times, attached = self.attach(measurements)
        return BatchProblem(self.layout, self.suite, times, attached, self.robust,
                            conditioning_directions(self.layout, measurements))

    def _ekf(self) -> OnlineSession:
        """The online session whose EKF gives the initial values (gated, this smoother's motion
        and biases), holding nothing."""
        return OnlineSession(self.robot, TrackerParams(motion=self.motion, tendon_bias=self.tendon_bias), keep=False)

    def initial_means(self, measurements: Iterable[Measurement], times: Sequence[int]) -> Array:
        """EKF means at the state times (T, n): the gated EKF runs causally over the same messages."""
        return self._means_at(self._ekf_pass(measurements)[0], times)

    def _ekf_pass(self, measurements: Iterable[Measurement]) -> tuple[dict[int, Array], OnlineSession]:
        """The EKF's means by stamp, and its session (whose fault monitor has decided which sensors
        were isolated when: :mod:`~iscr_fusion.estimation.faults`)."""
        session = self._ekf()
        return {e.t_ns: e.mean for e in session.run(measurements)}, session

    def _means_at(self, by_t: dict[int, Array], times: Sequence[int]) -> Array:
        """The means ``by_t`` at the state times (the last one before, or the prior)."""
        last, _ = self.layout.prior()
        X0 = np.empty((len(times), self.layout.size))
        for k, t in enumerate(times):
            last = by_t.get(t, last)
            X0[k] = last
        return X0

    def _marginals_failed(self, exc: RuntimeError, problem: BatchProblem, means: list[Array]
                          ) -> tuple[list[Array], str]:
        """Where gtsam finds the information form indeterminate: without a robust loss or a
        conditioning prior, the chain's RTS smoother in covariance form (well conditioned for a tiny
        ``Q``, :mod:`.chain`) and how the marginals were computed; otherwise ``EstimationError``
        naming the state."""
        if problem.robust is None and problem.conditioning is None and problem.times:
            try:
                return (chain_marginals(self.layout, problem.times, problem.attached, means),
                        "RTS in covariance form (gtsam's information form was ill-conditioned)")
            except np.linalg.LinAlgError:
                pass
        raise EstimationError(indeterminate_message(str(exc), problem.times, self.motion)) from None

    def stream_conditioning(self, measurements: Iterable[Measurement], window_s: float
                            ) -> tuple[Conditioning | None, Iterator[Measurement]]:
        """The conditioning prior of a streamed (fixed-lag) run, and the stream to read on.

        The rule of the batch smoother (:func:`~iscr_fusion.estimation.weak.conditioning_directions`)
        applied to the sensors that report in the stream's first ``window_s`` seconds (stamps at
        most ``window_s`` after the first message's): a stream cannot know the whole recording's,
        and its first state is added to the window before any later one.  With the random-walk
        model nothing is read ahead; otherwise the messages of the first window are read, and
        given back first.
        """
        it = iter(measurements)
        if self.layout.motion != "constant_velocity":
            return None, it
        head: list[Measurement] = []
        for m in it:
            head.append(m)
            if m.t_ns - head[0].t_ns > window_s * 1e9:
                break
        first = [m for m in head if m.t_ns - head[0].t_ns <= window_s * 1e9]
        return conditioning_directions(self.layout, first), itertools.chain(head, it)

    # ------------------------------------------------------------------ entry points
    def smooth(self, measurements: Sequence[Measurement],
               progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Batch smoothing of a whole recording: means and marginal covariances at every strings message."""
        t0 = time.perf_counter()
        by_t, ekf = self._ekf_pass(measurements)
        periods = ekf.tracker.faults.intervals()
        if periods:  # the sensors the EKF isolated leave their factors out over the same periods
            measurements = masked(measurements, periods)
        problem = self.batch_problem(measurements)
        times = problem.times
        n = len(times)
        X0 = self._means_at(by_t, times)
        cost0 = problem.linearize(X0)[1]
        t_build = time.perf_counter() - t0
        opt = levenberg_marquardt(problem, X0, self.max_iterations, self.tol, progress)
        t_opt = time.perf_counter() - t0 - t_build
        nis = problem.whitened_residuals(opt.linear)
        means, lin, info = list(opt.values), opt.linear, (opt.iterations, opt.converged, opt.cost)
        del opt  # free the linear system as soon as gtsam holds its copy
        marginals_by = "gtsam (the Bayes tree of the batched linear system)"
        try:
            covs = problem.marginals(lin)
        except RuntimeError as exc:
            covs, marginals_by = self._marginals_failed(exc, problem, means)
        del lin
        res = RunResult("smoother", times, means, covs, self.layout.n_q, self.layout.names)
        res.nis = nis
        res.elapsed_s = time.perf_counter() - t0
        dof = sum(d for _, d in res.nis)
        chi = sum(v for v, _ in res.nis)
        res.info = {"states": n, "factors": problem.n_factors,
                    "iterations": f"{info[0]} ({'converged' if info[1] else 'not converged'})",
                    "cost": f"{cost0:.6g} -> {info[2]:.6g}",
                    "whitened residuals": f"chi2/dof {chi / max(dof, 1):.3f} over {dof} readings, "
                                          f"RMS {np.sqrt(chi / max(dof, 1)):.3f} sigma",
                    "time": f"build + init {t_build:.2f} s, optimise {t_opt:.2f} s, marginals "
                            f"{res.elapsed_s - t_build - t_opt:.2f} s"}
        if self.robust:
            res.info["robust"] = self.robust
        if problem.conditioning is not None:
            res.info["conditioning"] = problem.conditioning.describe()
        res.info["marginals"] = marginals_by
        res.counts = {"readings": dof}
        res.info |= ekf.tracker.faults.info()
        del problem
        self._attach_readings(res, measurements)
        return res

    def _attach_readings(self, res: RunResult, measurements: Sequence[Measurement]) -> None:
        """Measured and predicted string readings at every state (for plots), the string models
        evaluated for a chunk of states at a time."""
        string_models = [m for m in self.suite.models if m.kind == "strings"]
        strings = strings_of(measurements)
        n = min(len(strings), len(res.means))
        for c0 in range(0, n, LINEARIZE_CHUNK):
            X_c = np.asarray(res.means[c0:c0 + LINEARIZE_CHUNK], dtype=float)
            preds = [(model.names, model.evaluate_all(X_c)[0].tolist()) for model in string_models]
            for k, m in enumerate(strings[c0:c0 + LINEARIZE_CHUNK]):
                pred: dict[str, float] = {}
                for names, h in preds:
                    hk = h[k]
                    pred.update((nm, hk[i]) for i, nm in enumerate(names) if nm in m.readings)
                res.measured.append(dict(m.readings))
                res.predicted.append(pred)
                res.innovations.append({k2: as_reading(m.readings[k2]) - v for k2, v in pred.items()})
                res.rejected.append([])

    def smooth_incremental(self, measurements: Sequence[Measurement], window_s: float,
                           progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Fixed-lag smoothing (gtsam ``IncrementalFixedLagSmoother``) with a ``window_s`` lag."""
        t0 = time.perf_counter()
        res = RunResult(f"fixed-lag smoother ({window_s:g} s)", [], [], [], self.layout.n_q, self.layout.names)
        for s in self.smooth_stream(measurements, window_s, res, progress):
            res.t_ns.append(s.t_ns)
            res.means.append(s.mean)
            res.covs.append(s.cov)
        res.n_estimates = None
        res.elapsed_s = time.perf_counter() - t0
        self._attach_readings(res, measurements)
        return res

    def smooth_stream(self, measurements: Iterable[Measurement], window_s: float, out: RunResult,
                      progress: Callable[[int, int], None] | None = None) -> Iterator[SmoothedState]:
        """Fixed-lag smoothing in one pass over a stream of messages in stamp order: the smoothed
        stream of an :class:`~iscr_fusion.estimation.online.OnlineSession` whose EKF has this
        smoother's motion and biases (the default gate), i.e. ``track --lag S`` with the same
        settings gives the same estimates (:class:`FixedLagSmoother`).  Readings the EKF's gate
        rejects are left out of the graph (as ``track --lag`` leaves them out: one gating).

        The EKF gives the initial values; a state gets its factors once the next strings message
        with a later stamp arrives (the joints messages between are then attached to the nearer
        state, as :meth:`attach` does), and its fixed-lag estimate is yielded when it is about to
        leave the window (and every state still in the window at the end).  Memory is bounded by
        the window.  ``out`` gets ``info``, ``n_estimates`` and, in ``elapsed_s``, the time spent
        smoothing.  Every state gets the conditioning prior decided on the stream's first window
        (:meth:`stream_conditioning`).
        """
        conditioning, measurements = self.stream_conditioning(measurements, window_s)
        fls = FixedLagSmoother(self.robot, window_s, self.motion, self.tendon_bias, self.robust,
                               conditioning=conditioning, decide_conditioning=False)
        fls.progress = progress
        session = OnlineSession(self.robot, TrackerParams(motion=self.motion, tendon_bias=self.tendon_bias),
                                keep=False, smoother=fls)
        for m in measurements:
            session.feed(m)
            for s in session.smoothed():
                yield dataclasses.replace(s, smoothed=False)  # the run's one stream
        session.flush()
        for s in session.end_smoothing():
            yield dataclasses.replace(s, smoothed=False)
        out.n_estimates = fls.n_estimates
        out.elapsed_s = fls.busy_s
        out.info = {"states": fls.n_states, "window": f"{window_s:g} s"} | session.tracker.faults.info()
        if conditioning is not None:
            out.info["conditioning"] = conditioning.describe()


class FixedLagSmoother:
    """A fixed-lag smoother fed one message at a time (gtsam ``IncrementalFixedLagSmoother`` over the
    factors of :meth:`Smoother.state_factors`): the smoothed stream beside an
    :class:`~iscr_fusion.estimation.online.OnlineSession`'s EKF, and ``smooth --window``.

    One state ``X(k)`` per strings message.  State ``k`` (stamp ``t_k``) gets its factors -- the
    process factor from ``k - 1`` with ``dt = t_k - t_{k-1}``, the conditioning prior, its strings
    readings and the joints messages nearest to it (:func:`~iscr_fusion.estimation.types.attach_nearest`)
    -- once a strings message with a later stamp arrives; its initial value is the EKF's final
    estimate at ``t_k`` (:meth:`initial`; the last one given before, else the prior).  Before state
    ``k`` is added, every state ``j`` with ``t_j < t_k - S`` (``S`` the window, seconds from the first
    strings message) leaves the window: its estimate then, the mean ``E[x_j | z_{<=k-1}]`` of the
    linearised window (ISAM2, relinearisation threshold :data:`RELINEARIZE_THRESHOLD`) and its
    marginal covariance (symmetrised), is emitted, stamped ``t_j``.  So each state is emitted once,
    about ``S`` after its stamp, and :meth:`finish` emits the states still in the window.  The
    window holds about ``S`` times the strings rate states: the work per message does not grow
    with the stream, nor does memory.

    With the constant-velocity model and ``decide_conditioning``, the conditioning prior is that of
    :meth:`Smoother.stream_conditioning`: the messages of the first ``S`` seconds are held until a
    later one arrives, then decided on and smoothed (the smoothed stream is ``S`` behind anyway).

    :meth:`set_window` shortens the window (a live session that cannot keep up): states older than
    the new window leave it at the next state added.

    Parameters
    ----------
    robot : the description.  window_s : the lag ``S`` [s].  motion, tendon_bias, robust : as
    :class:`Smoother`.  conditioning : a conditioning prior decided by the caller (with
    ``decide_conditioning=False``).
    """

    def __init__(self, robot: Robot, window_s: float, motion: str = "random_walk", tendon_bias: bool = False,
                 robust: str | None = None, conditioning: Conditioning | None = None,
                 decide_conditioning: bool = True) -> None:
        if not window_s > 0:
            raise ValueError(f"the window must be > 0 s, not {window_s!r}")
        self.config = Smoother(robot, motion, tendon_bias, robust)
        self.layout = self.config.layout
        self.window_s = float(window_s)
        self.progress: Callable[[int, int], None] | None = None
        self._conditioning = conditioning
        self._decide = decide_conditioning and self.layout.motion == "constant_velocity"
        self.n_estimates = 0
        self.n_states = 0
        self.busy_s = 0.0
        """Seconds spent smoothing (:meth:`add`, :meth:`finish`)."""
        self._start()

    def _start(self) -> None:
        prm = gtsam.ISAM2Params()
        prm.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
        prm.relinearizeSkip = RELINEARIZE_SKIP
        self.fls = gtsam.IncrementalFixedLagSmoother(self.window_s, prm)
        self._ekf_mean: dict[int, Array] = {}
        self._last_mean, _ = self.layout.prior()
        self._times: dict[int, int] = {}  # the times of the states pending or in the window
        self._pending: list[tuple[int, list[dict[str, float]]]] = []  # (state index, readings) not yet added
        self._joints: list[Measurement] = []  # joints messages not yet attached
        self._live: list[int] = []
        self._t_first: int | None = None
        self._head: list[Measurement] | None = [] if self._decide and self._conditioning is None else None
        self._next = 0
        self._oldest = 0

    def reset(self) -> None:
        """Start again with an empty window (the EKF restarted; the counts are kept)."""
        self._start()

    @property
    def states_in_window(self) -> int:
        """States added to gtsam's window and not yet emitted."""
        return len(self._live)

    def set_window(self, window_s: float) -> None:
        """Change the lag ``S`` [s] (gtsam's ``setSmootherLag``): it applies from the next state added."""
        self.window_s = float(window_s)
        self.fls.setSmootherLag(self.window_s)

    def initial(self, t_ns: int, mean: Array) -> None:
        """The EKF's final estimate at ``t_ns``: the initial value of the state stamped ``t_ns`` (may be
        called from another thread than :meth:`add`: one dictionary store)."""
        self._ekf_mean[int(t_ns)] = mean

    def add(self, m: Measurement) -> list[SmoothedState]:
        """Take one message (in stamp order): the estimates that left the window."""
        c0 = time.perf_counter()
        out: list[SmoothedState] = []
        if self._head is not None:
            self._head.append(m)
            if m.t_ns - self._head[0].t_ns <= self.window_s * 1e9:
                self.busy_s += time.perf_counter() - c0
                return out
            head, self._head = self._head, None
            first = [h for h in head if h.t_ns - head[0].t_ns <= self.window_s * 1e9]
            self._conditioning = conditioning_directions(self.layout, first)
            for h in head:
                out += self._add(h)
        else:
            out = self._add(m)
        self.busy_s += time.perf_counter() - c0
        return out

    def finish(self) -> list[SmoothedState]:
        """The end of the stream: every state still pending or in the window, estimated now."""
        c0 = time.perf_counter()
        out: list[SmoothedState] = []
        if self._head is not None:  # the stream ended within its first window
            head, self._head = self._head, None
            self._conditioning = conditioning_directions(self.layout, head) if head else None
            for h in head:
                out += self._add(h)
        self._attach_joints(self._pending)
        out += self._add_pending()
        out += [self._take(j) for j in self._live]
        self._live.clear()
        self.busy_s += time.perf_counter() - c0
        return out

    @property
    def conditioning(self) -> Conditioning | None:
        """The conditioning prior at every state (None without one, or before it is decided)."""
        return self._conditioning

    def _add(self, m: Measurement) -> list[SmoothedState]:
        ready: list[SmoothedState] = []
        pending = self._pending
        if m.kind == "joints":
            self._joints.append(m)
            return ready
        if self._t_first is None:
            self._t_first = m.t_ns
        k = self._next
        self._next += 1
        self.n_states += 1
        self._times[k] = m.t_ns
        new = (k, [m.readings])
        if pending and m.t_ns > self._times[pending[-1][0]]:
            self._attach_joints(pending + [new])
            ready = self._add_pending()
            pending.append(new)
        else:
            pending.append(new)
            if len(pending) == 1 and self._joints:
                self._attach_joints(pending)  # joints before the first strings message: the first state
        return ready

    def _take(self, j: int) -> SmoothedState:
        self.n_estimates += 1
        return SmoothedState(self._times[j], np.asarray(self.fls.calculateEstimateVector(X(j))),
                             symmetrize(self.fls.marginalCovariance(X(j))))

    def _attach_joints(self, states: list[tuple[int, list[dict[str, float]]]]) -> None:
        """The buffered joints messages onto the nearest of ``states`` (as :meth:`Smoother.attach`)."""
        if states:
            attach_nearest([self._times[k] for k, _ in states], self._joints, [r for _, r in states])
            self._joints.clear()

    def _add_pending(self) -> list[SmoothedState]:
        out: list[SmoothedState] = []
        times, live = self._times, self._live
        t_first = self._t_first or 0
        for k, readings in self._pending:
            tk = (times[k] - t_first) * 1e-9
            while live and (times[live[0]] - t_first) * 1e-9 < tk - self.window_s:
                out.append(self._take(live.pop(0)))
            g = gtsam.NonlinearFactorGraph()
            for f in self.config.state_factors(k, times, readings, self._conditioning)[0]:
                g.add(f)
            self._last_mean = self._ekf_mean.pop(times[k], self._last_mean)
            for t in [t for t in list(self._ekf_mean) if t < times[k]]:  # (list(): one step, while
                self._ekf_mean.pop(t, None)  # another thread may add) means of stamps no state has
            v = gtsam.Values()
            v.insert(X(k), np.asarray(self._last_mean, dtype=float))
            self.fls.update(g, v, {X(k): tk})
            live.append(k)
            while self._oldest < min(live[0], k - 1):  # the times no factor needs any more (bounded memory)
                times.pop(self._oldest, None)
                self._oldest += 1
            if self.progress and (k % PROGRESS_EVERY == 0):
                self.progress(k + 1, k + 1)
        self._pending.clear()
        return out
