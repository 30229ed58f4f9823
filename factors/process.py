"""Process and prior factors over the estimation state."""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from iscr_fusion.estimation.kalman import MIN_DT
from iscr_fusion.estimation.models import StateLayout

Array = NDArray[np.float64]


def _covariance_noise(Q: Array) -> Any:
    d = np.diag(Q)
    if np.allclose(Q, np.diag(d)):
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(d))
    return gtsam.noiseModel.Gaussian.Covariance(Q)


def process_factor(layout: StateLayout, k0: int, k1: int, dt: float) -> Any:
    """``x_1 = F x_0 + w``, ``w ~ N(0, Q(dt))`` between consecutive states.

    Random walk (``F = I``): gtsam's native ``BetweenFactorVector`` with zero measurement.
    Constant velocity: a ``CustomFactor`` with error ``x_1 - F x_0`` and Jacobians ``-F``, ``I``.
    """
    F, Q = layout.process(max(float(dt), MIN_DT))
    noise = _covariance_noise(Q)
    n = layout.size
    if layout.motion == "random_walk":
        return gtsam.BetweenFactorVector(k0, k1, np.zeros(n), noise)
    I = np.eye(n)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        x0, x1 = values.atVector(k0), values.atVector(k1)
        if jacobians is not None:
            jacobians[0] = -F
            jacobians[1] = I
        return x1 - F @ x0

    return gtsam.CustomFactor(noise, [k0, k1], error)


def prior_factor(layout: StateLayout, key: int, mean: Array | None = None, cov: Array | None = None) -> Any:
    """Gaussian prior on a state (default: the layout's prior)."""
    mu0, P0 = layout.prior()
    mean = mu0 if mean is None else np.asarray(mean, dtype=float)
    cov = P0 if cov is None else np.asarray(cov, dtype=float)
    return gtsam.PriorFactorVector(key, mean, _covariance_noise(cov))


def direction_prior_factor(key: int, V: Array, sigma: Array) -> Any:
    """Zero-mean prior on the components ``V^T x`` of a state along the columns of ``V``
    (``sigma`` their standard deviations): error ``V^T x``, Jacobian ``V^T``."""
    Vt = np.ascontiguousarray(np.asarray(V, dtype=float).T)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        if jacobians is not None:
            jacobians[0] = Vt
        out: Array = Vt @ values.atVector(key)
        return out

    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigma, dtype=float)), [key], error)
