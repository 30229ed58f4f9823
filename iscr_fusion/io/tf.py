"""TF and the robot description in estimate bags (``datasets/README.md`` section 8), with rosbags.

An estimate bag written for a robot carries, besides the estimates of section 4:

* ``/robot_description`` (``std_msgs/msg/String``): the URDF of
  :func:`~iscr_fusion.kinematics.urdf.urdf_xml`, once, at the first estimate's time, on a latched
  connection (transient-local in ROS 2, ``latching=1`` in ROS 1), so ``ros2 bag play`` serves it
  to a late RViz;
* ``/tf`` (``tf2_msgs/msg/TFMessage``): with every estimate, stamped with it, one
  ``TransformStamped`` per URDF link (``header.frame_id`` the parent link, ``child_frame_id``
  the link): base -> joint links -> disk frames -> tip
  (:class:`~iscr_fusion.kinematics.urdf.FrameTree`).

A viewer that opens the bag (Foxglove, RViz through ``ros2 bag play``) shows the robot moving.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .._typing import Array
from ..conventions import DISKS_PER_SEGMENT, ROBOT_DESCRIPTION, TF
from ..errors import OutputError
from ..estimation.types import Estimate
from ..kinematics.lie import quaternion_xyzw
from ..kinematics.robot import Robot
from ..kinematics.urdf import FrameTree, urdf_xml
from ..safeio import write_text_atomic
from .wire import encode_tf_message, matrices_to_poses


class BagWriter(Protocol):
    """What this module needs of :class:`iscr_fusion.io.bags.BagWriter` (no import: ``bags`` calls here)."""

    ts: Any
    T: Any

    def header(self, t_ns: int, frame_id: str) -> Any: ...

    def latch(self, topic: str, msgtype: str) -> None: ...

    def write(self, topic: str, msg: Any, t_ns: int) -> None: ...

    def write_raw(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None: ...

    def next_seq(self) -> int: ...

    @property
    def ros1(self) -> bool: ...

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
TF_MESSAGE_DEFINITION = "geometry_msgs/TransformStamped[] transforms\n"
"""``tf2_msgs/TFMessage``, registered where a type store lacks it (rosbags' ROS 1 store)."""


def tf_message(w: BagWriter, t_ns: int, edges: list[tuple[str, str]], transforms: Array) -> Any:
    """A ``tf2_msgs/msg/TFMessage`` of ``(parent, child)`` edges and their transforms (K, 4, 4), stamped ``t_ns``."""
    if TF_MESSAGE not in w.ts.types:
        from rosbags.typesys import get_types_from_msg
        w.ts.register(get_types_from_msg(TF_MESSAGE_DEFINITION, TF_MESSAGE))
    T = w.ts.types
    quats = quaternion_xyzw(transforms[:, :3, :3])
    out = []
    for (parent, child), M, q in zip(edges, transforms, quats.tolist()):
        p = M[:3, 3].tolist()
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=w.header(t_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))))
    return T[TF_MESSAGE](transforms=out)


class TfWriter:
    """Adds ``/robot_description`` (once) and ``/tf`` (per estimate) to an estimate bag being written."""

    def __init__(self, robot: Robot, disks: int = DISKS_PER_SEGMENT) -> None:
        self.robot = robot
        self.tree = FrameTree(robot, disks)
        self.urdf = urdf_xml(robot, disks)
        self._described = False

    def write(self, w: BagWriter, est: Estimate) -> None:
        """Write the frames of ``est`` (and, the first time, the URDF) into ``w``: the ``/tf``
        message encoded in one pass from its pose rows (:func:`iscr_fusion.io.wire.encode_tf_message`,
        byte-identical to :func:`tf_message` serialised by rosbags)."""
        if not self._described:
            w.latch(ROBOT_DESCRIPTION, STRING)
            w.write(ROBOT_DESCRIPTION, w.T[STRING](data=self.urdf), est.t_ns)
            self._described = True
            if TF_MESSAGE not in w.ts.types:  # rosbags' ROS 1 store lacks it: needed for the connection
                from rosbags.typesys import get_types_from_msg
                w.ts.register(get_types_from_msg(TF_MESSAGE_DEFINITION, TF_MESSAGE))
        q = np.asarray(est.mean[: self.robot.state_size], dtype=float)
        backbone = est.backbone if len(est.backbone) == self.tree.disks * len(self.robot.segments) else None
        if backbone is None and est.strain:  # the disks of the stretched robot, like the estimate's backbone
            from ..estimation.propagate import stretched_frames
            backbone = stretched_frames(self.robot, q, np.asarray(est.mean)[[i for _, i in est.strain]],
                                        [j for j, _ in est.strain], self.tree.disks)
        rows = matrices_to_poses(self.tree.transforms(q, backbone))
        seqs = [w.next_seq() for _ in self.tree.edges] if w.ros1 else None
        w.write_raw(TF, TF_MESSAGE, encode_tf_message(est.t_ns, self.tree.edges, rows, w.ros1, seqs), est.t_ns)


def write_urdf(robot: Robot, source: str | Path, path: str | Path, disks: int = DISKS_PER_SEGMENT,
               force: bool = False) -> str:
    """Write the URDF of ``robot`` to ``path`` atomically (a temporary sibling renamed into place);
    returns the text.  ``OutputError`` when ``path`` exists (without ``force``), is the robot's
    ``source`` description, is not a regular file or lies in a missing folder."""
    from .descriptions import check_output
    path = Path(path)
    text = urdf_xml(robot, disks)
    check_output(Path(source), path, force)
    write_text_atomic(path, text, OutputError)
    return text
