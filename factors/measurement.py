"""Measurement factors: ``e(x) = h(x) - z`` whitened by ``diag(sigma)``, optionally robust."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from iscr_fusion.estimation.models import EncoderModel, StringModel, TendonModel

Array = NDArray[np.float64]

ROBUST = ("huber", "cauchy")
DEFAULT_K = {"huber": 1.345, "cauchy": 2.3849}  # 95% efficiency constants


def noise_model(sigma: Array, robust: str | None = None, k: float | None = None) -> Any:
    """``Diagonal.Sigmas(sigma)``, wrapped in a Huber or Cauchy m-estimator when ``robust``."""
    base = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigma, dtype=float))
    if robust is None:
        return base
    if robust not in ROBUST:
        raise ValueError(f"robust must be one of {', '.join(ROBUST)}, not {robust!r}")
    est = gtsam.noiseModel.mEstimator.Huber if robust == "huber" else gtsam.noiseModel.mEstimator.Cauchy
    return gtsam.noiseModel.Robust.Create(est.Create(k if k is not None else DEFAULT_K[robust]), base)


def measurement_factor(model: StringModel | TendonModel | EncoderModel, key: int, names: Sequence[str],
                       z: Array, robust: str | None = None, k: float | None = None) -> gtsam.CustomFactor:
    """One vector factor on the state ``key`` for the readings ``z`` of ``names``.

    Error ``h(x) - z`` [m or rad] with the model's analytic Jacobian ``H(x)`` (m, n).
    """
    names = list(names)
    z = np.asarray(z, dtype=float)
    sigma = model.sigma[model.indices(names)]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        ev = model.evaluate(values.atVector(key), names)
        if jacobians is not None:
            jacobians[0] = ev.H
        return ev.h - z

    return gtsam.CustomFactor(noise_model(sigma, robust, k), [key], error)


def string_factor(model: StringModel, key: int, names: Sequence[str], z: Array,
                  robust: str | None = None, k: float | None = None) -> gtsam.CustomFactor:
    """String readings of one segment (eqs. 4 and 6 of the seed paper: A. L. Orekhov, J. Seo,
    N. Simaan, *Kinematics and Shape Sensing of a Collaborative Continuum Robot*)."""
    return measurement_factor(model, key, names, z, robust, k)


def tendon_factor(model: TendonModel, key: int, names: Sequence[str], z: Array,
                  robust: str | None = None, k: float | None = None) -> gtsam.CustomFactor:
    """Actuation-tendon readings of one segment, plus their bias when it is in the state."""
    return measurement_factor(model, key, names, z, robust, k)


def encoder_factor(model: EncoderModel, key: int, names: Sequence[str], z: Array,
                   robust: str | None = None, k: float | None = None) -> gtsam.CustomFactor:
    """Revolute-joint encoder readings."""
    return measurement_factor(model, key, names, z, robust, k)
