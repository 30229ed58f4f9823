"""The node's settings: command-line flags and ROS parameters of the same names (section 8)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ..conventions import (
    DEFAULT_GATE,
    DISKS_PER_SEGMENT,
    MARKER_RATE,
    MOTIONS,
    OUTPUT_DEPTH,
    POINTS_PER_SEGMENT,
    REORDER_S,
)
from ..errors import IscrFusionError

MAX_LAG_S = 60.0
"""Largest ``lag`` [s] (the window's states are all held in the smoother)."""


@dataclass(frozen=True)
class NodeConfig:
    """The node's settings; each is also a ROS parameter of the same name (``--ros-args -p gate:=0.999``),
    which overrides the command-line flag.

    robot : robot description YAML.  motion, tendon_bias, gate, no_gating, iterations : the
    tracker's (as ``track``).  points_per_segment : backbone frames per segment.  disks : disk
    links per segment of the URDF and ``/tf``.  sigma : n-sigma of the marker ellipsoids.
    reorder : longest hold of a message in the reorder buffer [s] (0: fuse on arrival).
    qos_reliability : ``reliable`` or ``best_effort`` (sensor subscriptions).  qos_depth : their
    history depth, 0 = keep all.  output_depth : keep-last depth of the outputs.  markers :
    publish the marker array.  marker_rate : at most this many marker arrays per second [Hz] (wall
    clock; 0: with every estimate), and always when readings are (or stop being) rejected.
    diagnostics_period : seconds between diagnostics reports (and checks of the sensor topics'
    publishers).  lag : a fixed-lag smoother over the last ``lag`` seconds beside the EKF
    (``/iscr/estimate/smoothed/*``; 0: none).
    """

    robot: str = ""
    motion: str = "random_walk"
    tendon_bias: bool = False
    gate: float = DEFAULT_GATE
    no_gating: bool = False
    iterations: int = 1
    points_per_segment: int = POINTS_PER_SEGMENT
    disks: int = DISKS_PER_SEGMENT
    sigma: float = 2.0
    reorder: float = REORDER_S
    qos_reliability: str = "reliable"
    qos_depth: int = 0
    output_depth: int = OUTPUT_DEPTH
    markers: bool = True
    marker_rate: float = MARKER_RATE
    diagnostics_period: float = 1.0
    lag: float = 0.0

    def checked(self) -> NodeConfig:
        """The settings with their types enforced (``IscrFusionError`` naming a bad one)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            default = getattr(NodeConfig, f.name)
            try:
                if isinstance(default, bool):
                    if not isinstance(v, bool):
                        raise TypeError
                elif isinstance(default, int):
                    if isinstance(v, bool) or int(v) != v:
                        raise TypeError
                    v = int(v)
                elif isinstance(default, float):
                    if isinstance(v, (bool, str)) or not np.isfinite(float(v)):
                        raise TypeError
                    v = float(v)
                elif not isinstance(v, str):
                    raise TypeError
            except (TypeError, ValueError):
                raise IscrFusionError(f"parameter {f.name}: expected a {type(default).__name__}, got {v!r}") from None
            out[f.name] = v
        c = NodeConfig(**out)
        problems = [
            (c.motion in MOTIONS, "motion", f"must be one of {', '.join(MOTIONS)}"),
            (0 <= c.gate < 1, "gate", "must be in [0, 1)"),
            (c.iterations >= 1, "iterations", "must be >= 1"),
            (c.points_per_segment >= 2, "points_per_segment", "must be >= 2"),
            (c.disks >= 2, "disks", "must be >= 2"),
            (c.sigma > 0, "sigma", "must be > 0"),
            (c.reorder >= 0, "reorder", "must be >= 0"),
            (c.qos_reliability in ("reliable", "best_effort"), "qos_reliability", "must be reliable or best_effort"),
            (c.qos_depth >= 0, "qos_depth", "must be >= 0 (0: keep all)"),
            (c.output_depth >= 1, "output_depth", "must be >= 1"),
            (c.marker_rate >= 0, "marker_rate", "must be >= 0 (0: with every estimate)"),
            (c.diagnostics_period > 0, "diagnostics_period", "must be > 0"),
            (0 <= c.lag <= MAX_LAG_S, "lag", f"must be from 0 (no smoother) to {MAX_LAG_S:g} s"),
        ]
        for ok, name, text in problems:
            if not ok:
                raise IscrFusionError(f"parameter {name}: {text}, got {getattr(c, name)!r}")
        if not c.robot:
            raise IscrFusionError("no robot description: give --robot ROBOT.yaml (or --ros-args -p robot:=ROBOT.yaml)")
        return c


def declare_parameters(node: Any, config: NodeConfig) -> NodeConfig:
    """Declare every :class:`NodeConfig` field as a ROS parameter (default: ``config``'s value) and
    return the settings with the overrides of ``--ros-args -p`` applied."""
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for f in fields(config):
        p = node.declare_parameter(f.name, getattr(config, f.name), ParameterDescriptor(dynamic_typing=True))
        values[f.name] = p.value
    return replace(config, **values).checked()
