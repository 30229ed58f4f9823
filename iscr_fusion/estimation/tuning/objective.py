"""The objective of ``tune`` and its optimisers: Fisher scoring, EM and L-BFGS-B.

The objective is the EKF's innovation log-likelihood linearised along the EKF's prior means
(:class:`~iscr_fusion.estimation.likelihood.Linearization`), in the log-scales ``u`` of the
parameters, plus a weak log-normal prior on every scale::

    f(u) = log L(d(u), r(u)) - |u|^2 / (2 PRIOR_LOG_STD^2)

On that linear model the value, its exact gradient and its Fisher information (carried along the
filter), or the RTS smoother's statistics (the gradient by Fisher's identity, and the EM update),
cost no kinematics.  Each optimiser maximises ``f`` over the box ``|u_i| <= log(BOUND)``; which one
is fastest to the same optimum is measured by ``benchmarks/bench_tune.py --methods``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..._typing import Array
from ..likelihood import Linearization, Statistics
from ..models import StateLayout
from .parameters import BOUND, NoiseParameter, masks, scales
from .result import Method

PRIOR_LOG_STD = 1.0
"""The weak log-normal prior of every scale: ``u ~ N(0, PRIOR_LOG_STD^2)`` (a factor e for one
standard deviation).  With Fisher information ``I`` in ``u`` it moves a scale's log from the
maximum-likelihood value by the fraction ``1 / (1 + I)``: below 1% for any parameter that the
recording determines to 10%; where the recording carries almost no information it keeps the
optimiser from crawling along a flat likelihood to a bound (and the parameter is then reported
as not determined and left at its hand-set value)."""
SCALE_TOL = 1e-2
"""Outer iterations stop when no log-scale moves more than this; EM stops when none moves more
than a tenth of it."""
MAX_INNER = 200
"""Optimiser iterations per linearisation at most."""
MAX_STEP = 1.0
"""Largest change of a log-scale in one scoring step (a factor e^2)."""
GAIN_TOL = 0.1
"""Scoring stops when a step raises (or would raise) the log-likelihood by less than this: a
change far below the 1.92 of a significant one, and below a third of a standard deviation for a
parameter the recording determines well."""
STEP_HALVINGS = 20
"""Step halvings of a scoring step that lowers the likelihood, at most."""
FTOL = 1e-11
"""L-BFGS-B: relative change of the log-likelihood at which it stops."""
GTOL = 1e-7
"""L-BFGS-B: largest gradient component per reading at which it stops."""


class Objective:
    """``f(u)`` on one linearisation: value, exact gradient and Fisher information (scoring), or the
    RTS-smoother statistics (EM, L-BFGS-B).

    Parameters
    ----------
    lin : Linearization
        The EKF linearised along its prior means.
    layout : StateLayout
        The estimation state.
    params : list of NoiseParameter
        The parameters ``u`` belongs to, shape (p,).
    fixed : sequence of (NoiseParameter, float)
        Parameters held at a log-scale (not optimised, their scale applied).
    """

    def __init__(self, lin: Linearization, layout: StateLayout, params: list[NoiseParameter],
                 fixed: Sequence[tuple[NoiseParameter, float]] = ()) -> None:
        self.lin, self.layout, self.params = lin, layout, params
        self.base = scales(layout, lin.n_groups, [p for p, _ in fixed], np.array([v for _, v in fixed]))
        self.masks = masks(layout, lin.n_groups, params)
        self.per = 1.0 / max(lin.readings, 1)
        self.evaluations = 0
        """Evaluations so far (value, score or statistics)."""
        self.info: Array | None = None
        """The Fisher information of the log-likelihood (without the prior) at the last score, (p, p)."""
        self.w = 1.0 / PRIOR_LOG_STD**2
        """The prior's precision on every log-scale."""

    def scales(self, u: Array) -> tuple[Array, Array]:
        """State scales ``d`` (n,) and group scales ``r`` (G,) at ``u``, the held parameters' applied."""
        d, r = scales(self.layout, self.lin.n_groups, self.params, u)
        return d * self.base[0], r * self.base[1]

    def score(self, u: Array) -> tuple[float, Array, Array]:
        """``f(u)``, its gradient (p,) and its Fisher information (p, p), the prior's included."""
        self.evaluations += 1
        ll, g, info = self.lin.score(*self.scales(u), *self.masks)
        self.info = info
        return ll - 0.5 * self.w * float(u @ u), g - self.w * u, info + self.w * np.eye(len(u))

    def loglik(self, u: Array) -> float:
        """``f(u)``."""
        self.evaluations += 1
        return self.lin.loglik(*self.scales(u)) - 0.5 * self.w * float(u @ u)

    def stats(self, u: Array) -> Statistics:
        """The RTS smoother's statistics at ``u`` (the prior not included)."""
        self.evaluations += 1
        return self.lin.statistics(*self.scales(u))

    def penalised(self, u: Array) -> tuple[float, Array]:
        """``f(u)`` and its gradient from the smoother statistics (Fisher's identity)."""
        st = self.stats(u)
        return st.loglik - 0.5 * self.w * float(u @ u), gradient(self.params, st) - self.w * u

    def __call__(self, u: Array) -> tuple[float, Array]:
        """``-f(u)`` and its gradient per reading (what L-BFGS-B minimises)."""
        f, g = self.penalised(u)
        return -f * self.per, -g * self.per


def gradient(params: list[NoiseParameter], st: Statistics) -> Array:
    """``d log L / du`` from the smoother statistics (Fisher's identity).

    For a sensor scale of group ``g``: ``sensor_g - count_g``; for a process scale over the states
    ``S``: ``sum_{i,j in S} process_ij - |S| steps``, plus ``sum_{i in S} prior_i - |S|`` for a bias
    (the terms of :class:`~iscr_fusion.estimation.likelihood.Statistics`).

    Returns
    -------
    Array
        Shape (p,).
    """
    g = np.zeros(len(params))
    for i, p in enumerate(params):
        if p.kind == "sensors":
            g[i] = st.sensor[p.group] - st.count[p.group]
            continue
        S = p.states
        g[i] = st.process[np.ix_(S, S)].sum() - len(S) * st.steps
        if p.kind == "bias":
            g[i] += st.prior[S].sum() - len(S)
    return g


def em_step(params: list[NoiseParameter], st: Statistics, u: Array, w: float = 0.0) -> Array:
    """One EM update of the log-scales.

    Without the prior each scale^2 becomes its mean normalised square, ``u_i + log(num / den) / 2``;
    with the prior ``-w u^2 / 2`` the M-step's objective ``-den v - num exp(-2 (v - u)) / 2 - w v^2 / 2``
    is concave and one Newton step from that value is taken.

    Returns
    -------
    Array
        The updated log-scales, shape (p,).
    """
    out = u.copy()
    for i, p in enumerate(params):
        if p.kind == "sensors":
            num, den = st.sensor[p.group], st.count[p.group]
        else:
            S = p.states
            num = st.process[np.ix_(S, S)].sum()
            den = len(S) * st.steps
            if p.kind == "bias":
                num += st.prior[S].sum()
                den += len(S)
        if den > 0 and num > 0:
            out[i] = u[i] + 0.5 * np.log(num / den)
            if w:
                v = out[i]
                f1 = -den + num * np.exp(-2.0 * (v - u[i])) - w * v
                f2 = -2.0 * num * np.exp(-2.0 * (v - u[i])) - w
                out[i] = v - f1 / f2
    return out


def scoring(obj: Objective, u0: Array, lim: float) -> Array:
    """Fisher scoring with step halving, projected on the bounds ``|u| <= lim``.

    Each step solves ``I du = g`` on the free parameters (those not at a bound with the gradient
    pointing out), is capped at ``MAX_STEP`` and halved until ``f`` does not fall; it stops when a
    step would gain less than ``GAIN_TOL`` (flat directions are not crawled along).
    """
    u = u0.copy()
    ll, g, info = obj.score(u)
    for _ in range(MAX_INNER):
        free = ~(((u >= lim - 1e-9) & (g > 0)) | ((u <= -lim + 1e-9) & (g < 0)))
        step = np.zeros_like(u)
        if free.any():
            sub = info[np.ix_(free, free)]
            sub = sub + 1e-9 * np.max(np.abs(np.diag(sub))) * np.eye(int(free.sum()))
            step[free] = np.linalg.lstsq(sub, g[free], rcond=None)[0]
        big = np.max(np.abs(step)) if step.size else 0.0
        if big > MAX_STEP:
            step *= MAX_STEP / big
        if 0.5 * float(g @ step) < GAIN_TOL:
            return u
        for _ in range(STEP_HALVINGS):
            un = np.clip(u + step, -lim, lim)
            lln = obj.loglik(un)
            if lln >= ll:
                break
            step *= 0.5
        else:
            return u
        u = un
        if lln - ll < GAIN_TOL:
            return u
        ll, g, info = obj.score(u)
    return u


def em(obj: Objective, u0: Array, lim: float) -> Array:
    """EM (:func:`em_step` with the prior) from ``u0``, clipped to ``|u| <= lim``, until no log-scale
    moves more than ``SCALE_TOL / 10`` or the log-likelihood stops rising."""
    u = u0.copy()
    prev = -np.inf
    for _ in range(MAX_INNER):
        st = obj.stats(u)
        un = np.clip(em_step(obj.params, st, u, obj.w), -lim, lim)
        if np.max(np.abs(un - u)) < 0.1 * SCALE_TOL or st.loglik - prev < 1e-9 * abs(st.loglik):
            return un
        prev = st.loglik
        u = un
    return u


def lbfgs(obj: Objective, u0: Array, lim: float) -> Array:
    """L-BFGS-B on ``-f`` per reading with the smoother's exact gradient, in the box ``|u| <= lim``."""
    from scipy.optimize import minimize
    res = minimize(obj, u0, jac=True, method="L-BFGS-B", bounds=[(-lim, lim)] * len(u0),
                   options={"maxiter": MAX_INNER, "ftol": FTOL, "gtol": GTOL})
    out: Array = np.asarray(res.x, dtype=float)
    return out


def maximise(obj: Objective, u0: Array, method: Method) -> Array:
    """The maximiser of ``obj`` from ``u0`` by ``method``, within ``|u| <= log(BOUND)``."""
    lim = float(np.log(BOUND))
    if method == "scoring":
        return scoring(obj, u0, lim)
    if method == "em":
        return em(obj, u0, lim)
    return lbfgs(obj, u0, lim)
