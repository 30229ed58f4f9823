"""Offline smoothing of whole recordings with a gtsam factor graph (``iscr-fusion smooth``).

Graph: one state ``X(k)`` (the estimation state of :class:`~iscr_fusion.estimation.models.StateLayout`)
per strings message; a prior on ``X(0)``; a process factor between consecutive states (noise
scaled by their time step); per strings message one string factor per segment; each joints
message attached to the *nearest* state in time
(:func:`~iscr_fusion.estimation.types.nearest_index`) as one tendon factor per segment and one
encoder factor.  All measurement factors come from :mod:`factors` and share the EKF's models.

Optimisation is Gauss–Newton with Levenberg–Marquardt damping driven from Python
(:mod:`iscr_fusion.estimation.optimizer`); the initial values are an EKF pass over the same
messages; marginal covariances come from ``gtsam.Marginals``.

For recordings too long for one batch, ``window_s`` selects gtsam's
``IncrementalFixedLagSmoother``: each state's estimate is taken when it is about to leave the
window (a fixed-lag smoothed estimate), and the rest at the end.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gtsam
import numpy as np

import factors

from .._typing import Array
from ..conventions import SMOOTHER_MAX_ITERATIONS as MAX_ITERATIONS
from ..kinematics.robot import Robot
from .models import SensorSuite, StateLayout, as_reading
from .optimizer import RELATIVE_TOL, optimize
from .propagate import symmetrize
from .replay import run_tracker
from .types import Measurement, RunResult, check_increasing, nearest_index, strings_of

PROGRESS_EVERY = 100
"""States between two progress callbacks of the fixed-lag smoother."""
RELINEARIZE_THRESHOLD = 1e-3
"""ISAM2 relinearisation threshold of the fixed-lag smoother [state units]."""


def X(k: int) -> int:
    """gtsam key of state ``k``."""
    return int(gtsam.symbol("x", k))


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
        t = np.array(times, dtype=np.int64)
        for m in measurements:
            if m.kind == "joints":
                attached[nearest_index(t, m.t_ns)].append(m.readings)
        return times, attached

    def state_factors(self, k: int, times: list[int], readings: list[dict[str, float]]
                      ) -> tuple[list[Any], list[int]]:
        """The factors that state ``k`` brings: the prior (``k = 0``) or the process factor from
        state ``k - 1``, then its measurement factors; and the dof of each measurement factor."""
        fs: list[Any] = [factors.prior_factor(self.layout, X(0)) if k == 0 else
                         factors.process_factor(self.layout, X(k - 1), X(k), (times[k] - times[k - 1]) * 1e-9)]
        dofs: list[int] = []
        for r in readings:
            for model, names, z in self.suite.split(r).groups:
                fs.append(factors.measurement_factor(model, X(k), names, z, self.robust))
                dofs.append(len(names))
        return fs, dofs

    def build_graph(self, measurements: Sequence[Measurement]
                    ) -> tuple[gtsam.NonlinearFactorGraph, list[int], list[tuple[int, int]]]:
        """The whole-recording factor graph, the state times, and (factor index, dof) of every
        measurement factor."""
        times, attached = self.attach(measurements)
        g = gtsam.NonlinearFactorGraph()
        meas: list[tuple[int, int]] = []
        for k, readings in enumerate(attached):
            fs, dofs = self.state_factors(k, times, readings)
            g.add(fs[0])
            for f, dof in zip(fs[1:], dofs):
                meas.append((g.size(), dof))
                g.add(f)
        return g, times, meas

    def initial_values(self, measurements: Sequence[Measurement], times: list[int]) -> gtsam.Values:
        """EKF means at the state times (the gated EKF runs causally over the same messages)."""
        res = run_tracker(self.robot, measurements, motion=self.motion, tendon_bias=self.tendon_bias)
        by_t = dict(zip(res.t_ns, res.means))
        v = gtsam.Values()
        last, _ = self.layout.prior()
        for k, t in enumerate(times):
            last = by_t.get(t, last)
            v.insert(X(k), np.asarray(last, dtype=float))
        return v

    def marginals(self, lin: gtsam.GaussianFactorGraph, values: gtsam.Values, n: int) -> list[Array]:
        """Marginal covariance of every state (symmetrised) from the linearisation at ``values``."""
        m = gtsam.Marginals(lin, values)
        return [symmetrize(m.marginalCovariance(X(k))) for k in range(n)]

    def whitened_residuals(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                           meas: list[tuple[int, int]]) -> list[tuple[float, int]]:
        """Per measurement factor: (sum of squared whitened residuals, dof) at the solution."""
        out = []
        for idx, dof in meas:
            f: Any = graph.at(idx)  # a NoiseModelFactor (the stubs type it as its base)
            e = f.unwhitenedError(values)
            nm = f.noiseModel()
            w = nm.whiten(e) if not isinstance(nm, gtsam.noiseModel.Robust) else nm.noise().whiten(e)
            out.append((float(w @ w), dof))
        return out

    # ------------------------------------------------------------------ entry points
    def smooth(self, measurements: Sequence[Measurement],
               progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Batch smoothing of a whole recording: means and marginal covariances at every strings message."""
        t0 = time.perf_counter()
        graph, times, meas = self.build_graph(measurements)
        n = len(times)
        keys = [X(k) for k in range(n)]
        values = self.initial_values(measurements, times)
        cost0 = graph.error(values)
        t_build = time.perf_counter() - t0
        opt = optimize(graph, values, keys, self.layout.size, robust=self.robust is not None,
                       max_iterations=self.max_iterations, tol=self.tol, progress=progress)
        t_opt = time.perf_counter() - t0 - t_build
        covs = self.marginals(opt.linear, opt.values, n)
        means = [opt.values.atVector(X(k)) for k in range(n)]
        res = RunResult("smoother", times, means, covs, self.layout.n_q, self.layout.names)
        res.nis = self.whitened_residuals(graph, opt.values, meas)
        res.elapsed_s = time.perf_counter() - t0
        dof = sum(d for _, d in res.nis)
        chi = sum(v for v, _ in res.nis)
        res.info = {"states": n, "factors": graph.size(),
                    "iterations": f"{opt.iterations} ({'converged' if opt.converged else 'not converged'})",
                    "cost": f"{cost0:.6g} -> {opt.cost:.6g}",
                    "whitened residuals": f"chi2/dof {chi / max(dof, 1):.3f} over {dof} readings, "
                                          f"RMS {np.sqrt(chi / max(dof, 1)):.3f} sigma",
                    "time": f"build + init {t_build:.2f} s, optimise {t_opt:.2f} s, marginals "
                            f"{res.elapsed_s - t_build - t_opt:.2f} s"}
        if self.robust:
            res.info["robust"] = self.robust
        res.counts = {"readings": dof}
        self._attach_readings(res, measurements)
        return res

    def _attach_readings(self, res: RunResult, measurements: Sequence[Measurement]) -> None:
        """Measured and predicted string readings at every state (for plots)."""
        string_models = [m for m in self.suite.models if m.kind == "strings"]
        for m, x in zip(strings_of(measurements), res.means):
            pred: dict[str, float] = {}
            for model in string_models:
                names = [nm for nm in model.names if nm in m.readings]
                if names:
                    pred.update(zip(names, model.evaluate(x, names).h.tolist()))
            res.measured.append(dict(m.readings))
            res.predicted.append(pred)
            res.innovations.append({k: as_reading(m.readings[k]) - v for k, v in pred.items()})
            res.rejected.append([])

    def smooth_incremental(self, measurements: Sequence[Measurement], window_s: float,
                           progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Fixed-lag smoothing (gtsam ``IncrementalFixedLagSmoother``) with a ``window_s`` lag."""
        t0 = time.perf_counter()
        times, attached = self.attach(measurements)
        n = len(times)
        init = self.initial_values(measurements, times)
        prm = gtsam.ISAM2Params()
        prm.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
        prm.relinearizeSkip = 1
        fls = gtsam.IncrementalFixedLagSmoother(float(window_s), prm)
        means: list[Array | None] = [None] * n
        covs: list[Array | None] = [None] * n
        tsec = [(t - times[0]) * 1e-9 for t in times]
        live: list[int] = []
        for k in range(n):
            # states about to leave the window: take their fixed-lag estimate now
            while live and tsec[live[0]] < tsec[k] - window_s:
                j = live.pop(0)
                means[j] = fls.calculateEstimateVector(X(j))
                covs[j] = symmetrize(fls.marginalCovariance(X(j)))
            g = gtsam.NonlinearFactorGraph()
            for f in self.state_factors(k, times, attached[k])[0]:
                g.add(f)
            v = gtsam.Values()
            v.insert(X(k), init.atVector(X(k)))
            fls.update(g, v, {X(k): tsec[k]})
            live.append(k)
            if progress and (k % PROGRESS_EVERY == 0 or k == n - 1):
                progress(k + 1, n)
        for j in live:
            means[j] = fls.calculateEstimateVector(X(j))
            covs[j] = symmetrize(fls.marginalCovariance(X(j)))
        res = RunResult(f"fixed-lag smoother ({window_s:g} s)", times, [np.asarray(m) for m in means],
                        [np.asarray(c) for c in covs], self.layout.n_q, self.layout.names)
        res.elapsed_s = time.perf_counter() - t0
        res.info = {"states": n, "window": f"{window_s:g} s"}
        self._attach_readings(res, measurements)
        return res
