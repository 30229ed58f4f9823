"""The RViz markers of estimate bags (``/iscr/estimate/markers``, ``visualization_msgs/msg/MarkerArray``).

The geometry is the live node's (:class:`~iscr_fusion.kinematics.markers.MarkerGeometry`):
the backbone as a line strip, the ``n``-sigma position ellipsoids along it and at the tip, and
the string and tendon paths; all in the base frame, with fixed ids per namespace (``backbone``,
``ellipsoids``, ``tip``, ``strings``: RViz and Foxglove update them in place) and one header per
array.  The disks are the URDF's (``/robot_description``), so they are not repeated here.

An array is written with the first estimate and then whenever at least ``1 / rate`` seconds of
stamp time have passed since the last one (:data:`~iscr_fusion.conventions.BAG_MARKER_RATE`), so
a bag's size grows with its duration, not with its message rate.  The types are the standard
ones: ROS 1 Noetic's (the md5sums RViz and ``rosbag`` expect) or ROS 2 Jazzy's, copied from
rosbags' stores into the writer's (:func:`register_marker_types`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._typing import Array
from ..estimation.types import Estimate
from ..kinematics.markers import COLORS, LINE_WIDTH, STRING_WIDTH, MarkerGeometry
from ..kinematics.robot import Robot

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MARKER_TYPES = ("visualization_msgs/msg/MarkerArray", "visualization_msgs/msg/Marker", "std_msgs/msg/ColorRGBA",
                "builtin_interfaces/msg/Duration", "sensor_msgs/msg/CompressedImage",
                "visualization_msgs/msg/UVCoordinate", "visualization_msgs/msg/MeshFile")
"""The types a MarkerArray needs beyond those of :data:`iscr_fusion.io.messages.DEFINITIONS`
(the last three in ROS 2 only)."""

SPHERE, LINE_STRIP = 2, 4
"""``visualization_msgs/msg/Marker`` types used."""


def register_marker_types(store: Any, ros1: bool) -> None:
    """Add the MarkerArray types to a writer's type store: the definitions of rosbags' ROS 1 Noetic
    store (``ros1``) or ROS 2 Jazzy store, so that the md5sums and schemas are the standard ones
    (kept as data in :mod:`iscr_fusion.io.marker_types`: no type store is imported)."""
    from .marker_types import fielddefs
    defs = fielddefs(ros1)
    store.register({name: defs[name] for name in MARKER_TYPES if name in defs and name not in store.fielddefs})


class BagMarkers:
    """The MarkerArray messages of an estimate bag being written.

    robot : the description; points_per_segment : the estimates' backbone frames per segment;
    sigma : the ellipsoids' ``n``-sigma; rate : the most arrays per second of stamp time [Hz]
    (0: one per estimate); frame_id : every header's frame.
    """

    def __init__(self, robot: Robot, points_per_segment: int, sigma: float, rate: float, frame_id: str) -> None:
        self.geometry = MarkerGeometry(robot, points_per_segment, sigma)
        self.period_ns = 0 if rate <= 0 else int(round(1e9 / rate))
        self.frame_id = frame_id
        self._last: int | None = None
        self._shared: dict[str, Any] | None = None
        self.written = 0

    def due(self, t_ns: int) -> bool:
        """Whether an array is written with the estimate stamped ``t_ns`` (and if so, count it as written)."""
        if self._last is not None and t_ns - self._last < self.period_ns:
            return False
        self._last = t_ns
        self.written += 1
        return True

    def _constants(self, w: Any) -> dict[str, Any]:
        """The parts every marker shares (colours, lifetime, the empty ROS 2 texture and mesh), made once."""
        if self._shared is None:
            T = w.T
            self._shared = {"color": {k: T["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)
                                      for k, (r, g, b, a) in COLORS.items()},
                            "lifetime": T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), "extra": {}}
            if not w.ros1:
                empty = np.zeros(0, dtype=np.uint8)
                self._shared["extra"] = dict(
                    texture_resource="", uv_coordinates=[],
                    texture=T["sensor_msgs/msg/CompressedImage"](header=w.header(0, ""), format="", data=empty),
                    mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=empty))
        return self._shared

    def message(self, w: Any, est: Estimate, topic: str) -> Any:
        """The MarkerArray of ``est`` as a rosbags message of ``w``'s type store (a
        :class:`~iscr_fusion.io.messages.MessageBuilder`; its ROS 1 header numbered on ``topic``)."""
        T = w.T
        shared = self._constants(w)
        Point, Pose, Quat, Vec = (T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Pose"],
                                  T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"])
        Marker = T["visualization_msgs/msg/Marker"]
        header = w.header(int(est.t_ns), self.frame_id, topic)
        geo = self.geometry
        frames = np.asarray(est.backbone, dtype=float)
        out: list[Any] = []

        def marker(ns: str, mid: int, kind: int, color: str, p: Array | None = None, q: Array | None = None,
                   scale: Array | tuple[float, float, float] = (1.0, 1.0, 1.0), points: Array | None = None) -> Any:
            x, y, z = (0.0, 0.0, 0.0) if p is None else (float(v) for v in p)
            qx, qy, qz, qw = (0.0, 0.0, 0.0, 1.0) if q is None else (float(v) for v in q)
            return Marker(header=header, ns=ns, id=mid, type=kind, action=0,
                          pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quat(x=qx, y=qy, z=qz, w=qw)),
                          scale=Vec(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
                          color=shared["color"][color], lifetime=shared["lifetime"], frame_locked=False,
                          points=[] if points is None else [Point(x=u, y=v, z=s) for u, v, s in points.tolist()],
                          colors=[], text="", mesh_resource="", mesh_use_embedded_materials=False, **shared["extra"])

        if len(frames):
            out.append(marker("backbone", 0, LINE_STRIP, "backbone", scale=(LINE_WIDTH, 0.0, 0.0),
                              points=frames[:, :3, 3]))
            if est.backbone_cov is not None and len(frames) == geo.n_points:
                centres, axes, qs = geo.backbone_ellipsoids(frames, np.asarray(est.backbone_cov, dtype=float))
                out += [marker("ellipsoids", j, SPHERE, "ellipsoid", c, q, a)
                        for j, (c, a, q) in enumerate(zip(centres, axes, qs))]
            if len(frames) == geo.n_points:
                out += [marker("strings", j, LINE_STRIP, "string", scale=(STRING_WIDTH, 0.0, 0.0),
                               points=geo.path_points(frames, name)) for j, name in enumerate(geo.string_names)]
        a, q = geo.tip_ellipsoid(est.tip_cov)
        out.append(marker("tip", 0, SPHERE, "tip", np.asarray(est.tip)[:3, 3], q, a))
        return T[MARKER_ARRAY](markers=out)
