"""The smoother's per-factor reference, for the tests: the whole recording as a gtsam graph of the
``CustomFactor`` s of :mod:`factors` (what the fixed-lag smoother adds state by state), optimised by
the library's own Levenberg–Marquardt loop, with gtsam's marginals and residuals.

The batched smoother (``iscr_fusion.estimation.batch_graph``) must agree with it to round-off:
both evaluate the whitened rows of ``iscr_fusion.estimation.factor_rows``.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from iscr_fusion.conventions import SMOOTHER_MAX_ITERATIONS
from iscr_fusion.estimation.optimizer import RELATIVE_TOL, Solution, levenberg_marquardt
from iscr_fusion.estimation.smoother import Smoother, X
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.estimation.weak import Conditioning, conditioning_directions


class GraphProblem:
    """A gtsam ``NonlinearFactorGraph`` over vector keys of size ``dim`` as the optimiser's ``Problem``:
    linearised with ``graph.linearize`` (gtsam's C++ optimisers copy all values into every Python
    factor call), solved as a ``GaussianFactorGraph``."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, keys: list[int], dim: int, robust: bool = False) -> None:
        self.graph = graph
        self.keys = keys
        self.dim = dim
        self.robust = robust
        self.zero = gtsam.VectorValues()
        for key in keys:
            self.zero.insert(key, np.zeros(dim))
        self.unit = gtsam.noiseModel.Unit.Create(dim)

    def linearize(self, x: gtsam.Values) -> tuple[gtsam.GaussianFactorGraph, float]:
        gfg = self.graph.linearize(x)
        # with robust losses the cost is evaluated exactly (the linearised one is IRLS-weighted)
        return gfg, float(self.graph.error(x) if self.robust else gfg.error(self.zero))

    def solve(self, lin: gtsam.GaussianFactorGraph, lam: float) -> gtsam.VectorValues:
        if lam > 0:
            lin = lin.clone()
            s = np.sqrt(lam) * np.eye(self.dim)
            for key in self.keys:
                lin.add(key, s, np.zeros(self.dim), self.unit)
        try:
            return lin.optimize()
        except RuntimeError:  # Cholesky finds it indeterminate: QR, as the batched problem does
            return lin.optimize(gtsam.EliminateQR)

    def retract(self, x: gtsam.Values, delta: gtsam.VectorValues) -> gtsam.Values:
        return x.retract(delta)

    def step_size(self, delta: gtsam.VectorValues) -> float:
        return float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0


@dataclass
class PerFactorGraph:
    """The per-factor graph of a recording: ``graph``, the state ``times``, (factor index, dof) of
    every measurement factor, the ``conditioning`` prior it holds (or None) and (factor index,
    state) of each of its factors."""

    graph: gtsam.NonlinearFactorGraph
    times: list[int]
    measurement: list[tuple[int, int]]
    conditioning: Conditioning | None
    conditioned: list[tuple[int, int]]

    @property
    def keys(self) -> list[int]:
        return [X(k) for k in range(len(self.times))]


def per_factor_graph(sm: Smoother, measurements: Sequence[Measurement]) -> PerFactorGraph:
    """The whole recording's graph of ``Smoother.state_factors`` (the batch rule of the conditioning prior)."""
    times, attached = sm.attach(measurements)
    conditioning = conditioning_directions(sm.layout, measurements)
    g = gtsam.NonlinearFactorGraph()
    meas: list[tuple[int, int]] = []
    cond: list[tuple[int, int]] = []
    for k, readings in enumerate(attached):
        fs, dofs = sm.state_factors(k, times, readings, conditioning)
        g.add(fs[0])
        for f, dof in zip(fs[1:], dofs):
            if dof:
                meas.append((g.size(), dof))
            else:  # the conditioning prior
                cond.append((g.size(), k))
            g.add(f)
    return PerFactorGraph(g, times, meas, conditioning, cond)


def values_of(states: np.ndarray) -> gtsam.Values:
    """States (T, n) as gtsam ``Values`` of the keys ``X(k)``."""
    v = gtsam.Values()
    for k, x in enumerate(states):
        v.insert(X(k), np.asarray(x, dtype=float))
    return v


def optimize(pf: PerFactorGraph, values: gtsam.Values, dim: int, robust: bool = False,
             max_iterations: int = SMOOTHER_MAX_ITERATIONS, tol: float = RELATIVE_TOL,
             progress: Callable[[int, int], None] | None = None) -> Solution[Any, Any]:
    """Minimise the per-factor graph from ``values`` with the library's loop."""
    return levenberg_marquardt(GraphProblem(pf.graph, pf.keys, dim, robust), values, max_iterations, tol, progress)


def marginals(lin: gtsam.GaussianFactorGraph, values: gtsam.Values, n: int) -> list[np.ndarray]:
    """gtsam's marginal covariance of every state of a linearisation (symmetrised)."""
    m = gtsam.Marginals(lin, values)
    out = []
    for k in range(n):
        P = m.marginalCovariance(X(k))
        out.append(0.5 * (P + P.T))
    return out


def whitened_residuals(pf: PerFactorGraph, values: gtsam.Values) -> list[tuple[float, int]]:
    """Per measurement factor: (sum of squared whitened residuals, dof), without the robust weight
    (the factors' errors are whitened already: their noise models are unit, or robust over unit)."""
    out = []
    for idx, dof in pf.measurement:
        e = pf.graph.at(idx).unwhitenedError(values)
        out.append((float(e @ e), dof))
    return out
