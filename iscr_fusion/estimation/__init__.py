"""Estimation: states, measurement and process models, the EKF, the smoother, the static solve.

Estimators take :class:`~iscr_fusion.estimation.types.Measurement` s and never read files.
The smoother (gtsam) is imported from :mod:`iscr_fusion.estimation.smoother` only where it is
used, so that importing this package stays light.
"""

from __future__ import annotations

from .models import EncoderModel, SensorSuite, StateLayout, StringModel, TendonModel
from .types import Estimate, EstimateTrack, Measurement, RunResult

__all__ = ["EncoderModel", "Estimate", "EstimateTrack", "Measurement", "RunResult", "SensorSuite", "StateLayout",
           "StringModel", "TendonModel"]
