"""The smoother's factors, written once: whitened residuals, their Jacobians, the robust losses.

Every factor of the smoothing problem is given here as its *whitened* residual ``r`` and the
Jacobians ``A`` of ``r`` with respect to the states it connects, so that the factor costs
``|r|^2 / 2`` (or ``rho(|r|)`` with a robust loss), in numpy, for one state or for a batch of
states along the leading axes.  The gtsam ``CustomFactor`` s of :mod:`factors` return these for
one state (with a unit noise model: gtsam whitens nothing itself, it only applies the robust
reweighting), and the batched problem of :mod:`~iscr_fusion.estimation.batch_graph` evaluates
them for every state at once; a linearisation ``r(x + dx) ~ r + A dx`` gives gtsam's
``JacobianFactor`` rows ``A`` and ``b = -r``.

* measurement ``e = h(x) - z`` of sensors with standard deviations ``sigma``:
  ``r = e / sigma``, ``A = H(x) / sigma`` (``h``, ``H`` from the sensor models);
* prior on a state: ``r = R_0 (x - mu_0)``, ``A = R_0``, with ``R_0^T R_0 = P_0^{-1}``;
* process between consecutive states: ``r = R (x_1 - F x_0)``, ``A_0 = -R F``, ``A_1 = R``, with
  ``F, Q`` the layout's transition over ``dt`` (at least :data:`MIN_DT`) and ``R^T R = Q^{-1}``;
* conditioning prior (:class:`~iscr_fusion.estimation.weak.Conditioning`): ``r = C x``,
  ``A = C = diag(1/sigma) V^T``;
* robust loss of a factor at its whitened error norm ``s = |r|`` (:func:`robust_loss`, gtsam's
  m-estimators with the constants :data:`ROBUST_K`): its cost is ``rho(s)`` and its rows are
  scaled by ``sqrt(w(s))`` (gtsam's block reweighting).

Every ``R`` is the upper-triangular square-root information (:func:`sqrt_information`).
"""

from __future__ import annotations

import numpy as np

from .._typing import Array
from .kalman import MIN_DT as MIN_DT
from .models import StateLayout

ROBUST_K = {"huber": 1.345, "cauchy": 2.3849}
"""The robust losses and their constants ``k`` (95% efficiency on Gaussian errors)."""
ROBUST_LOSSES = tuple(ROBUST_K)
"""The robust loss names."""


def sqrt_information(cov: Array) -> Array:
    """Square-root information of a covariance ``cov`` (n, n): the upper-triangular ``R`` (n, n)
    with ``R^T R = cov^{-1}`` (the transposed Cholesky factor of the information matrix)."""
    out: Array = np.linalg.cholesky(np.linalg.inv(cov)).T
    return out


def _apply(M: Array, x: Array) -> Array:
    """``M x`` over the leading axes: ``M`` (n, n) for every ``x`` (..., n), or one per ``x`` (..., n, n)."""
    if M.ndim == 2:
        out: Array = x @ M.T
    else:
        out = np.einsum("...ij,...j->...i", M, x)
    return out


# ---------------------------------------------------------------------- measurement
def measurement_rows(h: Array, z: Array, H: Array, sigma: Array, out: Array | None = None) -> tuple[Array, Array]:
    """Whitened residual and Jacobian rows of sensor readings.

    Parameters
    ----------
    h : (m,) predicted readings ``h(x)`` [m or rad] (one entry per row).
    z : (m,) measured readings, same units.
    H : (m, n) Jacobian ``dh/dx`` of the rows.
    sigma : (m,) standard deviation of each reading, same units.
    out : where to write ``A`` (may be ``H`` itself, to scale it in place).

    Returns
    -------
    r : (m,) ``(h - z) / sigma`` [1].
    A : (m, n) ``H / sigma``.
    """
    inv = 1.0 / sigma
    return (h - z) * inv, np.multiply(H, inv[:, None], out=out)


def robust_loss(kind: str, s: Array) -> tuple[Array, Array]:
    """Loss ``rho(s)`` and weight ``w(s)`` of gtsam's m-estimators at whitened error norms ``s`` [1].

    Huber (``k`` = ``ROBUST_K["huber"]``): ``rho = s^2/2`` for ``s <= k``, else ``k (s - k/2)``;
    ``w = min(1, k/s)``.  Cauchy: ``rho = k^2/2 log(1 + s^2/k^2)``; ``w = k^2 / (k^2 + s^2)``.
    """
    if kind not in ROBUST_K:
        raise ValueError(f"robust must be one of {', '.join(ROBUST_LOSSES)}, not {kind!r}")
    c = ROBUST_K[kind]
    s = np.abs(np.asarray(s, dtype=float))
    if kind == "huber":
        inside = s <= c
        return np.where(inside, 0.5 * s * s, c * (s - 0.5 * c)), np.where(inside, 1.0, c / np.where(inside, 1.0, s))
    return 0.5 * c * c * np.log1p(s * s / (c * c)), c * c / (c * c + s * s)


# ---------------------------------------------------------------------- prior
def prior_matrices(layout: StateLayout) -> tuple[Array, Array]:
    """The layout's prior as ``mu_0`` (n,) and its square-root information ``R_0`` (n, n)."""
    mu0, P0 = layout.prior()
    return mu0, sqrt_information(P0)


def prior_residual(mu0: Array, R0: Array, x: Array) -> Array:
    """``r = R_0 (x - mu_0)`` for states ``x`` (..., n); its Jacobian is ``R_0``."""
    return _apply(R0, x - mu0)


# ---------------------------------------------------------------------- process
def process_matrices(layout: StateLayout, dt: float) -> tuple[Array, Array]:
    """Transition ``F`` (n, n) over ``dt`` [s] (at least :data:`MIN_DT`) and the square-root
    information ``R`` (n, n) of its process noise ``Q(dt)``."""
    F, Q = layout.process(max(float(dt), MIN_DT))
    return F, sqrt_information(Q)


def process_jacobians(F: Array, R: Array) -> tuple[Array, Array]:
    """``A_0 = -R F`` and ``A_1 = R`` of :func:`process_residual` (each (n, n), or stacked (..., n, n))."""
    return -(R @ F), R


def process_residual(F: Array, R: Array, x0: Array, x1: Array) -> Array:
    """``r = R (x_1 - F x_0)`` of consecutive states ``x0``, ``x1`` (..., n); ``F``, ``R`` (n, n)
    for every pair, or one per pair (..., n, n)."""
    return _apply(R, x1 - _apply(F, x0))


# ---------------------------------------------------------------------- conditioning prior
def conditioning_residual(C: Array, x: Array) -> Array:
    """``r = C x`` of the conditioning prior ``C = diag(1/sigma) V^T`` (m, n) at states ``x`` (..., n);
    its Jacobian is ``C``."""
    return _apply(C, x)
