"""Gauss–Newton with Levenberg–Marquardt damping, driven from Python, over a linearisable problem.

:func:`levenberg_marquardt` minimises any :class:`Problem`: the smoother's batched problem
(:class:`~iscr_fusion.estimation.batch_graph.BatchProblem`: every state linearised in vectorised
model calls, the linear system solved by gtsam); the tests drive the per-factor gtsam graph of
the same factors through the same loop to check the batched one against it.

Every trial point is linearised once: without a robust loss the linearisation also gives the
cost ``1/2 |b|^2`` at ``delta = 0``.  A step is accepted when it does not raise the cost; each
rejection multiplies the damping ``lambda`` (added as ``lambda I`` per state) by 10, each
acceptance divides it by 10.  A linear system that cannot be solved (indeterminate) counts as a
rejection: the damping grows until it can.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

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
