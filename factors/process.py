"""Process factors between consecutive states, and the priors (on the first state, and the
conditioning prior on every state): the whitened rows of :mod:`iscr_fusion.estimation.factor_rows`."""

from __future__ import annotations

import gtsam
import numpy as np

from iscr_fusion._typing import Array
from iscr_fusion.estimation.factor_rows import (
    conditioning_residual,
    prior_matrices,
    prior_residual,
    process_jacobians,
    process_matrices,
    process_residual,
)
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.weak import Conditioning


def process_factor(layout: StateLayout, k0: int, k1: int, dt: float) -> gtsam.CustomFactor:
    """``x_1 = F x_0 + w``, ``w ~ N(0, Q(dt))`` between the states ``k0`` and ``k1``, ``dt`` [s] apart:
    ``r = R (x_1 - F x_0)``, Jacobians ``-R F`` and ``R`` (``R^T R = Q^-1``)."""
    F, R = process_matrices(layout, dt)
    A0, A1 = process_jacobians(F, R)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        if jacobians is not None:
            jacobians[0] = A0
            jacobians[1] = A1
        return process_residual(F, R, values.atVector(k0), values.atVector(k1))

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(layout.size), [k0, k1], error)


def prior_factor(layout: StateLayout, key: int) -> gtsam.CustomFactor:
    """The layout's Gaussian prior on the state ``key``: ``r = R_0 (x - mu_0)``, Jacobian ``R_0``."""
    mu0, R0 = prior_matrices(layout)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        if jacobians is not None:
            jacobians[0] = R0
        return prior_residual(mu0, R0, values.atVector(key))

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(layout.size), [key], error)


def conditioning_factor(key: int, conditioning: Conditioning) -> gtsam.CustomFactor:
    """The conditioning prior on the state ``key``: ``r = C x``, Jacobian ``C = diag(1/sigma) V^T``."""
    C = np.ascontiguousarray(conditioning.C)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        if jacobians is not None:
            jacobians[0] = C
        return conditioning_residual(C, values.atVector(key))

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(C)), [key], error)
