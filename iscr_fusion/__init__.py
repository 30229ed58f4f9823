"""iscr-fusion: probabilistic shape estimation for continuum robots with string potentiometers.

Subpackages, each with one job (dependencies point one way, ``CONTRIBUTING.md``):
:mod:`~iscr_fusion.kinematics` (modal curvature, Magnus backbone, routing),
:mod:`~iscr_fusion.estimation` (models, EKF, smoother, static solve),
:mod:`~iscr_fusion.simulation`, :mod:`~iscr_fusion.evaluation`, :mod:`~iscr_fusion.io`,
:mod:`~iscr_fusion.viz` and :mod:`~iscr_fusion.cli`.

The public names below are imported on first use, so ``import iscr_fusion`` stays fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from ._version import __version__

_PUBLIC = {
    "BagError": "iscr_fusion.errors",
    "IscrFusionError": "iscr_fusion.errors",
    "RobotDescriptionError": "iscr_fusion.errors",
    "EncoderModel": "iscr_fusion.estimation.models",
    "SensorSuite": "iscr_fusion.estimation.models",
    "StateLayout": "iscr_fusion.estimation.models",
    "StringModel": "iscr_fusion.estimation.models",
    "TendonModel": "iscr_fusion.estimation.models",
    "Measurement": "iscr_fusion.estimation.types",
    "OnlineSession": "iscr_fusion.estimation.online",
    "Revolute": "iscr_fusion.kinematics.robot",
    "Robot": "iscr_fusion.kinematics.robot",
    "Segment": "iscr_fusion.kinematics.segment",
    "ShapeSolution": "iscr_fusion.estimation.static",
    "solve_shape": "iscr_fusion.estimation.static",
    "solve_shape_linear": "iscr_fusion.estimation.static",
    "TrackEstimate": "iscr_fusion.estimation.tracker",
    "Tracker": "iscr_fusion.estimation.tracker",
    "TrackerParams": "iscr_fusion.estimation.tracker",
}

__all__ = sorted(_PUBLIC) + ["__version__"]

if TYPE_CHECKING:
    from .errors import BagError, IscrFusionError, RobotDescriptionError
    from .estimation.models import EncoderModel, SensorSuite, StateLayout, StringModel, TendonModel
    from .estimation.online import OnlineSession
    from .estimation.static import ShapeSolution, solve_shape, solve_shape_linear
    from .estimation.tracker import Tracker, TrackerParams, TrackEstimate
    from .estimation.types import Measurement
    from .kinematics.robot import Revolute, Robot
    from .kinematics.segment import Segment


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'iscr_fusion' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
