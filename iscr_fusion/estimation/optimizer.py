"""Gauss–Newton with Levenberg–Marquardt damping, driven from Python, over a linearisable problem.

One loop (:func:`levenberg_marquardt`) serves two problems:

* the batched smoothing problem (:class:`~iscr_fusion.estimation.batch_graph.BatchProblem`):
  every state linearised in vectorised model calls, the linear system solved by gtsam;
* any gtsam ``NonlinearFactorGraph`` (:func:`optimize`, :class:`GraphProblem`): linearised with
  ``graph.linearize`` (gtsam's C++ optimisers copy all values into every Python factor call,
  so one linearisation would be quadratic in the number of states), solved as a
  ``GaussianFactorGraph``.  The smoother's per-factor graph is kept for the fixed-lag path and
  as the reference the batched problem is tested against.

Every trial point is linearised once: without a robust loss the linearisation also gives the
cost ``1/2 |b|^2`` at ``delta = 0``.  A step is accepted when it does not raise the cost; each
rejection multiplies the damping ``lambda`` (added as ``lambda I`` per state) by 10, each
acceptance divides it by 10.  A linear system that cannot be solved (indeterminate) counts as a
rejection: the damping grows until it can.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import gtsam
import numpy as np

from ..conventions import SMOOTHER_MAX_ITERATIONS as MAX_ITERATIONS

RELATIVE_TOL = 1e-9
"""Convergence: the relative cost decrease of an accepted step."""
STEP_TOL = 1e-12
"""Convergence: the largest state step [state units]."""
DAMPING_TRIALS = 12
"""Damping increases tried per iteration before the point is taken as a minimum."""
MIN_DAMPING = 1e-3
"""Smallest nonzero Levenberg–Marquardt damping (added as ``lambda I`` per state)."""

P = TypeVar("P")  # a point (state values)
L = TypeVar("L")  # a linearisation at a point
D = TypeVar("D")  # a step


class Problem(Protocol[P, L, D]):
    """What :func:`levenberg_marquardt` needs: linearise at a point (with the cost there), solve
    the (damped) linear system, retract a step, and the largest entry of a step."""

    def linearize(self, x: P) -> tuple[L, float]: ...

    def solve(self, lin: L, lam: float) -> D: ...

    def retract(self, x: P, delta: D) -> P: ...

    def step_size(self, delta: D) -> float: ...


@dataclass
class Solution(Generic[P, L]):
    """The optimum ``values``, its linearisation ``linear``, the ``iterations``, the final ``cost``
    and whether it ``converged``."""

    values: P
    linear: L
    iterations: int
    cost: float
    converged: bool


def levenberg_marquardt(problem: Problem[P, L, D], x0: P, max_iterations: int = MAX_ITERATIONS,
                        tol: float = RELATIVE_TOL,
                        progress: Callable[[int, int], None] | None = None) -> Solution[P, L]:
    """Minimise the problem's cost from ``x0`` (see the module docstring)."""
    values = x0
    lin, cost = problem.linearize(values)
    lam = 0.0
    it = 0
    converged = False
    for it in range(1, max_iterations + 1):
        accepted = False
        for _ in range(DAMPING_TRIALS):
            try:
                delta = problem.solve(lin, lam)
            except RuntimeError:  # indeterminate without (enough) damping: damp more
                lam = max(MIN_DAMPING, 10.0 * lam)
                continue
            new = problem.retract(values, delta)
            new_lin, new_cost = problem.linearize(new)
            if new_cost <= cost:
                accepted = True
                break
            lam = max(MIN_DAMPING, 10.0 * lam)
        if progress:
            progress(it, max_iterations)
        if not accepted:
            converged = True  # no step lowers the cost: at a minimum within round-off
            break
        step = problem.step_size(delta)
        decrease = cost - new_cost
        values, lin, cost = new, new_lin, new_cost
        lam = lam / 10.0 if lam > MIN_DAMPING else 0.0
        if decrease <= tol * max(cost, 1e-300) or step < STEP_TOL:
            converged = True
            break
    return Solution(values, lin, it, float(cost), converged)


class GraphProblem:
    """A gtsam ``NonlinearFactorGraph`` over vector keys of size ``dim`` as a :class:`Problem`."""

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
        except RuntimeError:  # Cholesky finds it indeterminate: QR, which does not square the condition
            return lin.optimize(gtsam.EliminateQR)

    def retract(self, x: gtsam.Values, delta: gtsam.VectorValues) -> gtsam.Values:
        return x.retract(delta)

    def step_size(self, delta: gtsam.VectorValues) -> float:
        return float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0


@dataclass
class OptimizerResult:
    """The optimum ``values``, its linearisation ``linear`` (for the marginals), the number of
    ``iterations``, the final ``cost`` and whether it ``converged``."""

    values: gtsam.Values
    linear: gtsam.GaussianFactorGraph
    iterations: int
    cost: float
    converged: bool


def optimize(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int], dim: int,
             robust: bool = False, max_iterations: int = MAX_ITERATIONS, tol: float = RELATIVE_TOL,
             progress: Callable[[int, int], None] | None = None) -> OptimizerResult:
    """Minimise ``graph.error`` from ``values`` over the vector keys ``keys`` (each of size ``dim``).

    With ``robust`` losses the cost is evaluated exactly (the linearised one is IRLS-weighted).
    """
    sol: Solution[Any, Any] = levenberg_marquardt(GraphProblem(graph, keys, dim, robust), values,
                                                  max_iterations, tol, progress)
    return OptimizerResult(sol.values, sol.linear, sol.iterations, sol.cost, sol.converged)
