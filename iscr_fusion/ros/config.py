"""The node's settings: command-line flags and ROS parameters of the same names (section 8)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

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
from .bounds import BOUNDS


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
        """The settings with their types and bounds enforced (``IscrFusionError`` naming a bad one);
        the numbers obey :data:`~iscr_fusion.ros.bounds.BOUNDS`, as the command-line flags do."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            default = getattr(NodeConfig, f.name)
            bound = BOUNDS.get(f.name)
            if bound is not None:
                problem = bound.problem(v)
                if problem is not None:
                    raise IscrFusionError(f"parameter {f.name}: {problem}, got {_shown(v)}")
                v = int(v) if bound.integer else float(v)
            elif (isinstance(default, bool) and not isinstance(v, bool)) or \
                    (isinstance(default, str) and not isinstance(v, str)):
                raise IscrFusionError(f"parameter {f.name}: expected a {type(default).__name__}, got {_shown(v)}")
            out[f.name] = v
        c = NodeConfig(**out)
        problems = [
            (c.motion in MOTIONS, "motion", f"must be one of {', '.join(MOTIONS)}"),
            (c.qos_reliability in ("reliable", "best_effort"), "qos_reliability", "must be reliable or best_effort"),
        ]
        for ok, name, text in problems:
            if not ok:
                raise IscrFusionError(f"parameter {name}: {text}, got {_shown(getattr(c, name))}")
        if not c.robot:
            raise IscrFusionError("no robot description: give --robot ROBOT.yaml (or --ros-args -p robot:=ROBOT.yaml)")
        return c


def _shown(v: object) -> str:
    """``repr(v)``, at most 60 characters."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def declare_parameters(node: Any, config: NodeConfig) -> NodeConfig:
    """Declare every :class:`NodeConfig` field as a ROS parameter (default: ``config``'s value) and
    return the settings with the overrides of ``--ros-args -p`` applied; an override of a name
    the node does not have (a misspelling) is refused (``IscrFusionError`` naming it)."""
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for f in fields(config):
        p = node.declare_parameter(f.name, getattr(config, f.name), ParameterDescriptor(dynamic_typing=True))
        values[f.name] = p.value
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps the -p overrides for this node here
    unknown = sorted(name for name in overrides if not node.has_parameter(name))
    if unknown:
        known = ", ".join(f.name for f in fields(config))
        raise IscrFusionError(f"unknown parameter{'s' if len(unknown) > 1 else ''} "
                              f"{', '.join(_shown(n)[1:-1] for n in unknown[:5])} (the node has {known})")
    return replace(config, **values).checked()
