"""How well a recording determines each noise parameter: Fisher information, one-sided limits,
undetermined parameters.

At the optimum ``u*`` of a linearisation the standard deviation of each log-scale is
``sqrt(diag(I^-1))`` with ``I`` the Fisher information of the log-likelihood (its expected
curvature, the prior left out).  The likelihood of a noise variance is often flat on one side, so
where that standard deviation is large the likelihood itself is probed at a factor ``e`` either way.
"""

from __future__ import annotations

import numpy as np

from ..._typing import Array
from .objective import SCALE_TOL, Objective
from .parameters import BOUND
from .result import ParameterResult, Reason

UNDETERMINED_STD = 1.0
"""The probe of a poorly determined parameter: its log-scale moved this far (a factor e) either way.
A parameter is probed when its standard deviation exceeds a tenth of it."""
LR_THRESHOLD = 1.92
"""Half the 95% chi-square quantile with 1 dof: a likelihood drop below it is not significant."""
ONE_SIDED_DROP = 0.5
"""A parameter bounded from one side only is set where the likelihood is this much below its
maximum (the one-sided 1-sigma limit)."""
ONE_SIDED_STEPS = 8
"""Bisection steps of that search (in a log-scale range of ``2 log(BOUND)``: to about 5%)."""


def std(info: Array) -> Array:
    """Standard deviations ``sqrt(diag(I^-1))`` from an information matrix ``I`` (p, p).

    Where ``I`` is singular (smallest eigenvalue below ``1e-12`` times the largest) the least
    informed parameter is dropped and the rest retried; a dropped parameter, or one with no
    information at all, gets inf.

    Returns
    -------
    Array
        Shape (p,).
    """
    out = np.full(len(info), np.inf)
    ok = np.diag(info) > 0
    while ok.any():
        sub = info[np.ix_(ok, ok)]
        w = np.linalg.eigvalsh(sub)
        if w[0] > 1e-12 * w[-1]:
            out[ok] = np.sqrt(np.diag(np.linalg.inv(sub)))
            return out
        idx = np.flatnonzero(ok)
        ok[idx[np.argmin(np.diag(sub))]] = False  # drop the least informed and retry
    return out


def tolerance(obj: Objective) -> Array:
    """How far a re-linearisation may move each scale and still confirm the optimum: ``SCALE_TOL``,
    or a quarter of its standard deviation (prior included) at ``obj``'s last score when that is
    larger.  Shape (p,)."""
    tol = np.full(len(obj.params), SCALE_TOL)
    if obj.info is not None:
        tol = np.maximum(tol, 0.25 * std(obj.info + obj.w * np.eye(len(obj.params))))
    return tol


def assess(obj: Objective, u: Array) -> tuple[list[ParameterResult], Array]:
    """Each parameter's scale, standard deviation and status at the optimum ``u`` of ``obj``.

    A parameter whose standard deviation exceeds ``UNDETERMINED_STD / 10`` is probed: ``u_i`` moved
    by ``UNDETERMINED_STD`` either way (within the bound).  If neither side lowers the log-likelihood
    by ``LR_THRESHOLD``, the recording does not determine it (scale 1: the hand-set value); at the
    bound it is reported as such; if one side only is flat, the recording bounds it from the other
    side only and it is set at its one-sided limit (:func:`one_sided_limit`).  The parameters are
    assessed in order, each with the earlier ones' limits applied.

    Parameters
    ----------
    obj : Objective
        The objective at the last linearisation.
    u : Array
        Its optimum, shape (p,).

    Returns
    -------
    results : list of ParameterResult
        One per parameter of ``obj``.
    u : Array
        The log-scales with the one-sided limits set, shape (p,) (a copy).
    """
    u = u.copy()
    if not obj.params:
        return [], u
    ll, _, info = obj.lin.score(*obj.scales(u), *obj.masks)
    sd = std(info)
    lim = float(np.log(BOUND))
    out = []
    for i in range(len(u)):
        flat_sides: list[float] = []
        if not np.isfinite(sd[i]) or sd[i] > 0.1 * UNDETERMINED_STD:
            for side in (-1.0, 1.0):
                v = u.copy()
                v[i] = np.clip(v[i] + side * UNDETERMINED_STD, -lim, lim)
                if v[i] == u[i] or ll - obj.lin.loglik(*obj.scales(v)) < LR_THRESHOLD:
                    flat_sides.append(side)
        if len(flat_sides) == 2:
            out.append(ParameterResult(obj.params[i], 1.0, float(sd[i]), Reason.FLAT))
            continue
        if abs(u[i]) > lim - 1e-6:
            reason = Reason.ABOVE_BOUND if u[i] > 0 else Reason.BELOW_BOUND
        elif flat_sides:
            up = flat_sides[0] < 0  # flat below: bounded from above
            u[i] = one_sided_limit(obj, u, i, ll, 1.0 if up else -1.0, lim)
            reason = Reason.BOUNDED_ABOVE if up else Reason.BOUNDED_BELOW
        else:
            reason = Reason.FIT
        out.append(ParameterResult(obj.params[i], float(np.exp(u[i])), float(sd[i]), reason))
    return out, u


def one_sided_limit(obj: Objective, u: Array, i: int, ll: float, side: float, lim: float) -> float:
    """Where the log-likelihood, moving ``u_i`` towards ``side`` (the side the recording bounds),
    has fallen by ``ONE_SIDED_DROP`` from ``ll`` (bisection on the linearisation, ``ONE_SIDED_STEPS``
    steps): a value the recording does not reject, at the edge of its flat region (deep inside it
    the value is arbitrary, and a vanishing process noise makes the constant-velocity smoother's
    information matrix singular)."""
    lo, hi = float(u[i]), float(np.clip(u[i] + side * lim, -lim, lim))
    v = u.copy()
    v[i] = hi
    if ll - obj.lin.loglik(*obj.scales(v)) < ONE_SIDED_DROP:
        return hi
    for _ in range(ONE_SIDED_STEPS):
        mid = 0.5 * (lo + hi)
        v[i] = mid
        if ll - obj.lin.loglik(*obj.scales(v)) < ONE_SIDED_DROP:
            lo = mid
        else:
            hi = mid
    return lo
