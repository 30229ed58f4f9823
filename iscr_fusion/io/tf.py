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

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .._typing import Array, IntArray
from ..conventions import DISKS_PER_SEGMENT, ROBOT_DESCRIPTION, TF
from ..errors import OutputError
from ..estimation.types import Estimate
from ..kinematics.lie import quaternion_xyzw
from ..kinematics.robot import Robot
from ..kinematics.urdf import FrameTree, urdf_xml
from ..safeio import write_text_atomic
from .wire import Layout, matrices_to_poses, tf_layout


class BagWriter(Protocol):
    """What this module needs of :class:`iscr_fusion.io.writer.BagWriter` (no import: the writer calls here)."""

    ts: Any
    T: Any

    def header(self, t_ns: int, frame_id: str, topic: str = "") -> Any: ...

    def latch(self, topic: str, msgtype: str) -> None: ...

    def write(self, topic: str, msg: Any, t_ns: int) -> None: ...

    @property
    def ros1(self) -> bool: ...


TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"


def tf_message(w: BagWriter, t_ns: int, edges: list[tuple[str, str]], transforms: Array) -> Any:
    """A ``tf2_msgs/msg/TFMessage`` of ``(parent, child)`` edges and their transforms (K, 4, 4), stamped
    ``t_ns``, as rosbags message objects (the reference the bytes of :class:`TfWriter` are tested against;
    ``w``'s type store must hold ``tf2_msgs/msg/TFMessage``, as a :class:`~iscr_fusion.io.writer.BagWriter`'s does)."""
    T = w.ts.types
    quats = quaternion_xyzw(transforms[:, :3, :3])
    out = []
    for (parent, child), M, q in zip(edges, transforms, quats.tolist()):
        p = M[:3, 3].tolist()
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=w.header(t_ns, parent, TF), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))))
    return T[TF_MESSAGE](transforms=out)


class TfWriter:
    """``/robot_description`` (once, :meth:`describe`) and ``/tf`` (per estimate, :meth:`messages`)
    of an estimate bag being written.

    The ``/tf`` messages of a chunk of estimates are made together: the frames of every estimate
    of the chunk in one batched :meth:`~iscr_fusion.kinematics.urdf.FrameTree.transforms`, their
    pose rows in one :func:`~iscr_fusion.io.wire.matrices_to_poses`, and the messages filled into
    one byte array (:class:`~iscr_fusion.io.wire.Layout`), byte-identical to :func:`tf_message`
    serialised by rosbags (tested).
    """

    def __init__(self, robot: Robot, disks: int = DISKS_PER_SEGMENT) -> None:
        self.robot = robot
        self.tree = FrameTree(robot, disks)
        self.edges = self.tree.edges
        self._layouts: dict[bool, Layout] = {}
        self._described = False

    def describe(self, w: BagWriter, t_ns: int) -> None:
        """Write the URDF on the latched ``/robot_description``, stamped ``t_ns``, the first time only."""
        if self._described:
            return
        w.latch(ROBOT_DESCRIPTION, STRING)
        w.write(ROBOT_DESCRIPTION, w.T[STRING](data=urdf_xml(self.robot, self.tree.disks)), t_ns)
        self._described = True

    def rows(self, chunk: Sequence[Estimate]) -> Array:
        """Pose rows (M, K, 7) of the :attr:`edges` transforms of each estimate: its backbone where it
        has the URDF's disks, else the disks of its state (stretched by its axial strains)."""
        robot, disks = self.robot, self.tree.disks
        n_disks = disks * len(robot.segments)
        Q = np.stack([np.asarray(e.mean[: robot.state_size], dtype=float) for e in chunk])
        B = np.empty((len(chunk), n_disks, 4, 4))
        missing = []
        for i, e in enumerate(chunk):
            if len(e.backbone) == n_disks:
                B[i] = e.backbone
            elif e.strain:  # the disks of the stretched robot, like the estimate's backbone
                from ..estimation.propagate import stretched_frames
                B[i] = stretched_frames(robot, Q[i], np.asarray(e.mean)[[k for _, k in e.strain]],
                                        [j for j, _ in e.strain], disks)
            else:
                missing.append(i)
        if missing:
            B[missing] = robot.backbone(Q[missing], disks)
        return matrices_to_poses(self.tree.transforms(Q, B))

    def messages(self, chunk: Sequence[Estimate], t_ns: IntArray, ros1: bool, seqs: IntArray | None = None
                 ) -> list[bytes]:
        """The ``/tf`` message of each estimate of ``chunk`` (stamped ``t_ns`` (M,); ROS 1 header
        ``seqs`` (M, K), one per transform)."""
        layout = self._layouts.get(ros1)
        if layout is None:
            layout = self._layouts[ros1] = tf_layout(self.edges, ros1)
        rows = self.rows(chunk)
        return layout.encode(t_ns, rows.reshape(len(chunk), -1), seqs)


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
