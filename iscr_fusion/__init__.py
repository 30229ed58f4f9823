"""iscr-fusion: probabilistic shape estimation for continuum robots with string potentiometers."""

from __future__ import annotations

from .description import RobotDescriptionError
from .errors import BagError, IscrFusionError
from .models import EncoderModel, SensorSuite, StateLayout, StringModel, TendonModel
from .robot import Revolute, Robot
from .segment import Segment
from .static import ShapeSolution, solve_shape, solve_shape_linear
from .tracker import TrackEstimate, Tracker

__all__ = [
    "BagError", "EncoderModel", "IscrFusionError", "Revolute", "Robot", "RobotDescriptionError",
    "Segment", "SensorSuite", "ShapeSolution", "StateLayout", "StringModel", "TendonModel", "TrackEstimate",
    "Tracker",
    "solve_shape", "solve_shape_linear",
]
__version__ = "0.1.0"
