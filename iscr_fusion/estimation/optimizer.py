"""Gauss–Newton with Levenberg–Marquardt damping over a gtsam factor graph, driven from Python.

gtsam's C++ optimisers copy all values into every Python factor call (the cost grows with the
number of states, so one linearisation is quadratic); this loop linearises with
``graph.linearize`` (linear in the number of states), solves the damped
``GaussianFactorGraph`` and retracts.  Every trial point is linearised once: without a robust
loss the linearisation also gives the cost ``1/2 |b|^2`` at ``delta = 0``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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
    zero = gtsam.VectorValues()
    for key in keys:
        zero.insert(key, np.zeros(dim))
    gfg = graph.linearize(values)
    cost = graph.error(values) if robust else gfg.error(zero)
    lam = 0.0
    it = 0
    converged = False
    unit = gtsam.noiseModel.Unit.Create(dim)
    for it in range(1, max_iterations + 1):
        accepted = False
        for _ in range(DAMPING_TRIALS):
            lin = gfg
            if lam > 0:
                lin = gfg.clone()
                s = np.sqrt(lam) * np.eye(dim)
                for key in keys:
                    lin.add(key, s, np.zeros(dim), unit)
            try:
                delta = lin.optimize()
            except RuntimeError:  # Cholesky finds it indeterminate: QR, which does not square the condition
                try:
                    delta = lin.optimize(gtsam.EliminateQR)
                except RuntimeError:  # truly indeterminate without damping: damp more
                    lam = max(MIN_DAMPING, 10.0 * lam)
                    continue
            new = values.retract(delta)
            new_gfg = graph.linearize(new)
            new_cost = graph.error(new) if robust else new_gfg.error(zero)
            if new_cost <= cost:
                accepted = True
                break
            lam = max(MIN_DAMPING, 10.0 * lam)
        if progress:
            progress(it, max_iterations)
        if not accepted:
            converged = True  # no step lowers the cost: at a minimum within round-off
            break
        step = float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0
        decrease = cost - new_cost
        values, gfg, cost = new, new_gfg, new_cost
        lam = lam / 10.0 if lam > MIN_DAMPING else 0.0
        if decrease <= tol * max(cost, 1e-300) or step < STEP_TOL:
            converged = True
            break
    return OptimizerResult(values, gfg, it, float(cost), converged)
