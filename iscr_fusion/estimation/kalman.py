"""The Kalman filter's and the Rauch–Tung–Striebel smoother's steps, each numerical form written once.

The online tracker's filter is filterpy's ``ExtendedKalmanFilter`` (its ``predict`` and its
Joseph-form ``update``, :mod:`~iscr_fusion.estimation.tracker`).  The filters that are not a
filterpy object take their steps from here:

* :func:`predict`: ``x^- = F x``, ``P^- = F P F^T + Q`` (symmetrised) --
  :func:`~iscr_fusion.estimation.chain.chain_marginals` and
  :func:`~iscr_fusion.estimation.likelihood.ekf_pass`;
* :func:`joseph_update`: the update in Joseph form (filterpy's arithmetic, solved by one Cholesky
  factorisation) -- the same two, whose gain is that of the nonlinear model;
* :func:`simple_update`: the cheaper ``P^+ = P^- - K S K^T`` form, exact only for the optimal gain
  of a linear model -- the linearised filter of
  :class:`~iscr_fusion.estimation.likelihood.Linearization`, run for many parameter vectors;
* :func:`rts_step`: one backward step of the RTS smoother -- ``chain_marginals`` and
  ``Linearization.statistics``.

Every update takes a diagonal measurement covariance ``R = diag(r)`` (each reading has its own
sigma) and returns :class:`Update`: the posterior, the NIS ``y^T S^-1 y`` and ``log det S``
(the innovation log-likelihood's terms).  A covariance that is not numerically positive definite
raises ``numpy.linalg.LinAlgError``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from .._typing import Array
from .propagate import symmetrize

MIN_DT = 1e-6
"""Smallest time step [s] of a process model between two states: states with equal stamps still get
a positive-definite ``Q`` (the smoother's chain, its process factors and the batched graph)."""


class Update(NamedTuple):
    """What a measurement update gives: posterior mean ``x`` (n,) and covariance ``P`` (n, n), the
    normalised innovation squared ``nis = y^T S^-1 y`` and ``log_det_s = log det S``."""

    x: Array
    P: Array
    nis: float
    log_det_s: float


def predict(x: Array, P: Array, F: Array, Q: Array) -> tuple[Array, Array]:
    """The prediction ``x^- = F x``, ``P^- = F P F^T + Q`` (symmetrised).

    Parameters
    ----------
    x : (n,) mean.  P : (n, n) covariance.  F : (n, n) transition.  Q : (n, n) process covariance.
    """
    return F @ x, symmetrize(F @ P @ F.T + Q)


def innovation_covariance(P: Array, H: Array, r: Array) -> tuple[Array, Array]:
    """``P H^T`` (n, m) and ``S = H P H^T + diag(r)`` (m, m) for rows ``H`` (m, n) and variances ``r`` (m,)."""
    PHt = P @ H.T
    S = H @ PHt
    S.flat[:: len(r) + 1] += r
    return PHt, S


def _cholesky_solve(S: Array, rhs: Array, what: str) -> tuple[Array, Array]:
    """``(L, S^-1 rhs)`` by one LAPACK ``dposv`` (``L`` in the lower triangle)."""
    c, Z, info = lapack.dposv(S, rhs, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"{what} not positive definite")
    return c, Z


def joseph_update(x: Array, P: Array, H: Array, r: Array, y: Array, S: Array | None = None) -> Update:
    """The update in Joseph form, as filterpy's ``ExtendedKalmanFilter.update`` computes it:

    ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x^+ = x + K y``,
    ``P^+ = (I - K H) P (I - K H)^T + K R K^T`` (symmetrised), ``R = diag(r)``.

    One Cholesky solve of ``S`` gives ``K``, the NIS and ``log det S``.  The Joseph form keeps
    ``P^+`` positive semi-definite for any gain, so it suits a gain computed from a linearisation.

    Parameters
    ----------
    x : (n,) prior mean.  P : (n, n) prior covariance.  H : (m, n) measurement Jacobian.
    r : (m,) reading variances.  y : (m,) innovation ``z - h(x)``.
    S : (m, m) ``H P H^T + R`` when the caller has it (else computed).
    """
    n = len(x)
    PHt = P @ H.T
    if S is None:
        S = H @ PHt
        S.flat[:: len(r) + 1] += r
    c, Z = _cholesky_solve(S, np.concatenate([PHt.T, y[:, None]], axis=1), "innovation covariance")
    K = Z[:, :n].T
    I_KH = np.eye(n) - K @ H
    Pn = I_KH @ P @ I_KH.T + (K * r) @ K.T
    return Update(x + K @ y, symmetrize(Pn), float(y @ Z[:, n]), 2.0 * float(np.log(c.diagonal()).sum()))


def simple_update(x: Array, P: Array, H: Array, r: Array, y: Array) -> Update:
    """The update in its short form ``x^+ = x + K y``, ``P^+ = P - K S K^T = P - P H^T S^-1 H P``
    (symmetrised), ``S = H P H^T + diag(r)``: fewer products than :func:`joseph_update`, exact for
    the optimal gain of a linear model (the linearised filter of the likelihood).

    Parameters as :func:`joseph_update` (without ``S``).
    """
    n = len(x)
    m = len(y)
    HP = H @ P
    S = HP @ H.T
    S.flat[:: m + 1] += r
    b = np.empty((m, n + 1), order="F")
    b[:, 0] = y
    b[:, 1:] = HP
    c, W, info = lapack.dposv(S, b, lower=1, overwrite_a=1, overwrite_b=0)
    if info != 0:
        raise np.linalg.LinAlgError("innovation covariance not positive definite")
    Sy = W[:, 0]
    Pn = P - HP.T @ W[:, 1:]
    return Update(x + HP.T @ Sy, 0.5 * (Pn + Pn.T), float(y @ Sy), 2.0 * float(np.log(c.diagonal()).sum()))


def rts_step(Pf: Array, Pp: Array, FPf: Array, Ps: Array, xf: Array | None = None, xp: Array | None = None,
             xs: Array | None = None) -> tuple[Array | None, Array, Array]:
    """One backward step of the Rauch–Tung–Striebel smoother, from state ``k + 1`` to state ``k``:

    ``G = P_k F^T (P_{k+1}^-)^-1``, ``x_k^s = x_k + G (x_{k+1}^s - x_{k+1}^-)``,
    ``P_k^s = P_k + G (P_{k+1}^s - P_{k+1}^-) G^T`` (symmetrised); the smoothed cross-covariance
    is ``Cov(x_{k+1}, x_k | z) = P_{k+1}^s G^T``.

    Parameters
    ----------
    Pf : (n, n) filtered covariance ``P_k``.  Pp : (n, n) predicted covariance ``P_{k+1}^-``.
    FPf : (n, n) ``F P_k`` (``P_k`` itself for ``F = I``).  Ps : (n, n) smoothed ``P_{k+1}^s``.
    xf, xp, xs : (n,) filtered ``x_k``, predicted ``x_{k+1}^-`` and smoothed ``x_{k+1}^s`` means
        (None: covariances only).

    Returns
    -------
    ``(x_k^s or None, P_k^s, G^T)``.
    """
    _, Gt = _cholesky_solve(Pp, FPf, "predicted covariance")  # G^T = (P^-)^-1 F P_k
    G = Gt.T
    Ps_prev = Pf + G @ (Ps - Pp) @ Gt
    xs_prev = None if xf is None or xp is None or xs is None else xf + G @ (xs - xp)
    return xs_prev, 0.5 * (Ps_prev + Ps_prev.T), Gt
