"""Kinematics of the ISCR: modal curvature, Magnus backbone, routing paths and their Jacobians.

Nothing here knows about estimation, files or plots.  Conventions: ``datasets/README.md``
section 1 (segments) and section 2 (robot description).
"""

from __future__ import annotations

from .description import RobotDescriptionError, load_yaml, validate_description
from .robot import Revolute, Robot
from .routing import PathSet, PathSpec, Routing
from .segment import Segment

__all__ = ["PathSet", "PathSpec", "Revolute", "Robot", "RobotDescriptionError", "Routing", "Segment",
           "load_yaml", "validate_description"]
