"""Measurement factors: the whitened rows ``r = (h(x) - z) / sigma``, ``A = H / sigma``, optionally robust."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gtsam
import numpy as np

from iscr_fusion._typing import Array
from iscr_fusion.estimation.factor_rows import ROBUST_K, ROBUST_LOSSES, measurement_rows
from iscr_fusion.estimation.models import EncoderModel, StringModel, TendonModel


def _noise_model(dim: int, robust: str | None = None) -> Any:
    """The unit noise model of ``dim`` whitened rows, wrapped in gtsam's Huber or Cauchy
    m-estimator (constant :data:`~iscr_fusion.estimation.factor_rows.ROBUST_K`) when ``robust``."""
    unit = gtsam.noiseModel.Unit.Create(dim)
    if robust is None:
        return unit
    if robust not in ROBUST_K:
        raise ValueError(f"robust must be one of {', '.join(ROBUST_LOSSES)}, not {robust!r}")
    est = gtsam.noiseModel.mEstimator.Huber if robust == "huber" else gtsam.noiseModel.mEstimator.Cauchy
    return gtsam.noiseModel.Robust.Create(est.Create(ROBUST_K[robust]), unit)


def measurement_factor(model: StringModel | TendonModel | EncoderModel, key: int, names: Sequence[str],
                       z: Array, robust: str | None = None) -> gtsam.CustomFactor:
    """One vector factor on the state ``key`` for the readings ``z`` of ``names`` [m or rad]:
    :func:`~iscr_fusion.estimation.factor_rows.measurement_rows` of the model's ``h(x)`` and
    analytic Jacobian ``H(x)`` (m, n)."""
    names = list(names)
    z = np.asarray(z, dtype=float)
    sigma = model.sigma[model.indices(names)]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[Array] | None) -> Array:
        ev = model.evaluate(values.atVector(key), names)
        r, A = measurement_rows(ev.h, z, ev.H, sigma)
        if jacobians is not None:
            jacobians[0] = A
        return r

    return gtsam.CustomFactor(_noise_model(len(names), robust), [key], error)
