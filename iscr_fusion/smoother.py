"""Offline smoothing of whole recordings with a gtsam factor graph (``iscr-fusion smooth``).

Graph: one state ``X(k)`` (the estimation state of :class:`~iscr_fusion.models.StateLayout`)
per strings message; a prior on ``X(0)``; a process factor between consecutive states (noise
scaled by their time step); per strings message one string factor per segment; each joints
message attached to the *nearest* state (in time) as one tendon factor per segment and one
encoder factor.  All measurement factors come from :mod:`factors` and share the EKF's models.

Optimisation is Gauss–Newton with Levenberg–Marquardt damping, driven from Python
(``graph.linearize`` -> damped ``GaussianFactorGraph.optimize`` -> ``retract``), because
gtsam's C++ optimisers copy all values into every Python factor call (quadratic cost); this
loop is linear in the number of states.  The initial values are an EKF pass over the same
recording.  Marginal covariances come from ``gtsam.Marginals``.

For recordings too long for one batch, ``window_s`` selects gtsam's
``IncrementalFixedLagSmoother``: each state's estimate is taken when it is about to leave the
window (a fixed-lag smoothed estimate), and the rest at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import gtsam
import numpy as np
from numpy.typing import NDArray

import factors
from .bag import Recording
from .models import SensorSuite, StateLayout
from .pipeline import RunResult, run_tracker
from .propagate import symmetrize
from .robot import Robot

Array = NDArray[np.float64]


def X(k: int) -> int:
    """gtsam key of state ``k``."""
    return gtsam.symbol("x", k)


@dataclass
class _Problem:
    graph: gtsam.NonlinearFactorGraph
    times: list[int]
    measurement_factors: list[tuple[int, int]]  # (factor index, dof)


class Smoother:
    """Factor-graph smoother (see the module docstring).

    Parameters
    ----------
    robot : the description.  motion : ``random_walk`` or ``constant_velocity``.
    tendon_bias : estimate tendon biases.  robust : None, ``huber`` or ``cauchy``.
    max_iterations : Gauss–Newton iterations.  tol : relative cost decrease for convergence.
    """

    def __init__(self, robot: Robot, motion: str = "random_walk", tendon_bias: bool = False,
                 robust: str | None = None, max_iterations: int = 30, tol: float = 1e-9) -> None:
        self.robot = robot
        self.layout = StateLayout(robot, motion, tendon_bias)
        self.suite = SensorSuite(self.layout)
        self.robust = robust
        self.max_iterations = max_iterations
        self.tol = tol
        self.motion = motion
        self.tendon_bias = tendon_bias

    # ------------------------------------------------------------------ graph
    def _measurement_factors(self, key: int, readings: dict[str, float]) -> list[tuple[Any, int]]:
        out = []
        finite = {k: v for k, v in readings.items() if np.isfinite(v)}
        groups, _ = self.suite.split(finite)
        for model, names, z in groups:
            out.append((factors.measurement_factor(model, key, names, z, self.robust), len(names)))
        return out

    def attach(self, rec: Recording) -> tuple[list[int], list[list[dict[str, float]]]]:
        """State times (the strings messages) and, per state, the readings attached to it."""
        strings = rec.strings
        times = [m.t_ns for m in strings]
        attached: list[list[dict[str, float]]] = [[m.readings] for m in strings]
        t = np.array(times, dtype=np.int64)
        for m in rec.measurements:
            if m.kind != "joints":
                continue
            i = int(np.searchsorted(t, m.t_ns))
            if i == len(t) or (i > 0 and m.t_ns - t[i - 1] <= t[i] - m.t_ns):
                i -= 1
            attached[max(i, 0)].append(m.readings)
        return times, attached

    def build_graph(self, rec: Recording) -> _Problem:
        """The whole-recording factor graph."""
        times, attached = self.attach(rec)
        g = gtsam.NonlinearFactorGraph()
        meas: list[tuple[int, int]] = []
        g.add(factors.prior_factor(self.layout, X(0)))
        for k, (t, readings) in enumerate(zip(times, attached)):
            if k:
                g.add(factors.process_factor(self.layout, X(k - 1), X(k), (t - times[k - 1]) * 1e-9))
            for r in readings:
                for f, dof in self._measurement_factors(X(k), r):
                    meas.append((g.size(), dof))
                    g.add(f)
        return _Problem(g, times, meas)

    def initial_values(self, rec: Recording, times: list[int]) -> gtsam.Values:
        """EKF means at the state times (the gated EKF runs causally over the same messages)."""
        res = run_tracker(self.robot, rec, motion=self.motion, tendon_bias=self.tendon_bias)
        by_t = dict(zip(res.t_ns, res.means))
        v = gtsam.Values()
        mu0, _ = self.layout.prior()
        last = mu0
        for k, t in enumerate(times):
            last = by_t.get(t, last)
            v.insert(X(k), np.asarray(last, dtype=float))
        return v

    # ------------------------------------------------------------------ optimisation
    def optimize(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int],
                 progress: Callable[[int, int], None] | None = None
                 ) -> tuple[gtsam.Values, gtsam.GaussianFactorGraph, int, float, bool]:
        """Gauss–Newton with LM damping driven from Python.

        Every trial point is linearised once; without a robust loss that linearisation also gives
        the cost (``1/2 |b|^2`` at ``delta = 0``), so no factor is evaluated twice per iteration.
        Returns (values, linearisation at values, iterations, cost, converged).
        """
        exact = self.robust is not None  # robust losses: the linearised cost is IRLS-weighted
        d = self.layout.size
        zero = gtsam.VectorValues()
        for key in keys:
            zero.insert(key, np.zeros(d))
        gfg = graph.linearize(values)
        cost = graph.error(values) if exact else gfg.error(zero)
        lam = 0.0
        it = 0
        converged = False
        unit = gtsam.noiseModel.Unit.Create(d)
        for it in range(1, self.max_iterations + 1):
            accepted = False
            for _ in range(12):
                lin = gfg
                if lam > 0:
                    lin = gfg.clone()
                    s = np.sqrt(lam) * np.eye(d)
                    for key in keys:
                        lin.add(key, s, np.zeros(d), unit)
                delta = lin.optimize()
                new = values.retract(delta)
                new_gfg = graph.linearize(new)
                new_cost = graph.error(new) if exact else new_gfg.error(zero)
                if new_cost <= cost:
                    accepted = True
                    break
                lam = max(1e-3, 10.0 * lam)
            if progress:
                progress(it, self.max_iterations)
            if not accepted:
                converged = True  # no step lowers the cost: at a minimum within round-off
                break
            step = float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0
            decrease = cost - new_cost
            values, gfg, cost = new, new_gfg, new_cost
            lam = lam / 10.0 if lam > 1e-3 else 0.0
            if decrease <= self.tol * max(cost, 1e-300) or step < 1e-12:
                converged = True
                break
        return values, gfg, it, cost, converged

    def marginals(self, lin: gtsam.GaussianFactorGraph, values: gtsam.Values, n: int) -> list[Array]:
        """Marginal covariance of every state (symmetrised) from the linearisation at ``values``."""
        m = gtsam.Marginals(lin, values)
        return [symmetrize(m.marginalCovariance(X(k))) for k in range(n)]

    def whitened_residuals(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                           meas: list[tuple[int, int]]) -> list[tuple[float, int]]:
        """Per measurement factor: (sum of squared whitened residuals, dof) at the solution."""
        out = []
        for idx, dof in meas:
            f = graph.at(idx)
            e = f.unwhitenedError(values)
            nm = f.noiseModel()
            w = nm.whiten(e) if not isinstance(nm, gtsam.noiseModel.Robust) else nm.noise().whiten(e)
            out.append((float(w @ w), dof))
        return out

    # ------------------------------------------------------------------ entry points
    def smooth(self, rec: Recording, progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Batch smoothing of a whole recording: means and marginal covariances at every strings message."""
        t0 = time.perf_counter()
        prob = self.build_graph(rec)
        n = len(prob.times)
        keys = [X(k) for k in range(n)]
        values = self.initial_values(rec, prob.times)
        cost0 = prob.graph.error(values)
        t_build = time.perf_counter() - t0
        values, lin, iters, cost, conv = self.optimize(prob.graph, values, keys, progress)
        t_opt = time.perf_counter() - t0 - t_build
        covs = self.marginals(lin, values, n)
        means = [values.atVector(X(k)) for k in range(n)]
        res = RunResult("smoother", prob.times, means, covs, self.layout.n_q, self.layout.names)
        res.nis = self.whitened_residuals(prob.graph, values, prob.measurement_factors)
        res.elapsed_s = time.perf_counter() - t0
        dof = sum(d for _, d in res.nis)
        chi = sum(v for v, _ in res.nis)
        res.info = {"states": n, "factors": prob.graph.size(), "iterations": f"{iters} ({'converged' if conv else 'not converged'})",
                    "cost": f"{cost0:.6g} -> {cost:.6g}",
                    "whitened residuals": f"chi2/dof {chi / max(dof, 1):.3f} over {dof} readings, "
                                          f"RMS {np.sqrt(chi / max(dof, 1)):.3f} sigma",
                    "time": f"build + init {t_build:.2f} s, optimise {t_opt:.2f} s, marginals "
                            f"{res.elapsed_s - t_build - t_opt:.2f} s"}
        if self.robust:
            res.info["robust"] = self.robust
        res.counts = {"readings": dof}
        self._attach_readings(res, rec)
        return res

    def _attach_readings(self, res: RunResult, rec: Recording) -> None:
        """Measured and predicted string readings at every state (for plots)."""
        for m, x in zip(rec.strings, res.means):
            pred = {}
            for model in self.suite.models:
                if model.kind == "strings":
                    names = [nm for nm in model.names if nm in m.readings]
                    if names:
                        pred.update(zip(names, model.evaluate(x, names).h.tolist()))
            res.measured.append(dict(m.readings))
            res.predicted.append(pred)
            res.innovations.append({k: m.readings[k] - v for k, v in pred.items()})
            res.rejected.append([])

    def smooth_incremental(self, rec: Recording, window_s: float,
                           progress: Callable[[int, int], None] | None = None) -> RunResult:
        """Fixed-lag smoothing (gtsam ``IncrementalFixedLagSmoother``) with a ``window_s`` lag."""
        t0 = time.perf_counter()
        times, attached = self.attach(rec)
        n = len(times)
        init = self.initial_values(rec, times)
        prm = gtsam.ISAM2Params()
        prm.setRelinearizeThreshold(1e-3)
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
            v = gtsam.Values()
            v.insert(X(k), init.atVector(X(k)))
            if k == 0:
                g.add(factors.prior_factor(self.layout, X(0)))
            else:
                g.add(factors.process_factor(self.layout, X(k - 1), X(k), (times[k] - times[k - 1]) * 1e-9))
            for r in attached[k]:
                for f, _ in self._measurement_factors(X(k), r):
                    g.add(f)
            fls.update(g, v, {X(k): tsec[k]})
            live.append(k)
            if progress and (k % 100 == 0 or k == n - 1):
                progress(k + 1, n)
        for j in live:
            means[j] = fls.calculateEstimateVector(X(j))
            covs[j] = symmetrize(fls.marginalCovariance(X(j)))
        res = RunResult(f"fixed-lag smoother ({window_s:g} s)", times, [np.asarray(m) for m in means],
                        [np.asarray(c) for c in covs], self.layout.n_q, self.layout.names)
        res.elapsed_s = time.perf_counter() - t0
        res.info = {"states": n, "window": f"{window_s:g} s"}
        self._attach_readings(res, rec)
        return res
