"""ROS 2 messages of the node and of ros-play (``datasets/README.md`` sections 3, 4 and 8).

Sensor messages are ``sensor_msgs/msg/JointState`` (``name[]``, ``position[]``), as in bags;
the estimate messages are those of the estimate bags: the tip pose with its 6x6 covariance
(section 4), the backbone frames, the state mean and covariance.  Imported only once rclpy is
known to be importable (:func:`iscr_fusion.ros.runtime.require_rclpy`).
"""

from __future__ import annotations

import array
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (
    Pose,
    PoseArray,
    PoseWithCovarianceStamped,
    Quaternion,
    Transform,
    TransformStamped,
    Vector3,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout

from .._typing import Array
from ..estimation.types import Measurement
from ..kinematics.lie import quaternion_xyzw

NS = 1_000_000_000


class BadMessage(ValueError):
    """A sensor message that cannot be read (the node counts it as malformed and goes on)."""


def stamp(t_ns: int) -> Time:
    """``builtin_interfaces/Time`` of integer nanoseconds."""
    return Time(sec=int(t_ns // NS), nanosec=int(t_ns % NS))


def stamp_ns(t: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(t.sec) * NS + int(t.nanosec)


def header(t_ns: int, frame_id: str) -> Header:
    """A ``std_msgs/Header``."""
    return Header(stamp=stamp(t_ns), frame_id=frame_id)


def _doubles(x: Array) -> array.array[float]:
    a = array.array("d")
    a.frombytes(np.ascontiguousarray(x, dtype=np.float64).tobytes())
    return a


def state_array(mean: Array, cov: Array, names: list[str]) -> Float64MultiArray:
    """The state message: the mean, then the covariance row-major; ``layout.dim`` is ``state`` (n),
    ``covariance`` (n n), then one dimension of size 1 per state, labelled with its name."""
    n = len(mean)
    dims = [MultiArrayDimension(label="state", size=n, stride=n),
            MultiArrayDimension(label="covariance", size=n * n, stride=n * n)]
    dims += [MultiArrayDimension(label=name, size=1, stride=1) for name in names]
    return Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=0),
                             data=_doubles(np.concatenate([mean, np.asarray(cov).ravel()])))


class EstimateMessages:
    """The tip, backbone and state messages of a robot's estimates, built once and updated in place
    for each estimate (rclpy copies a message when it is published): about five times cheaper than
    building them anew, which matters at 100 Hz."""

    def __init__(self, frame_id: str, n_frames: int, names: list[str]) -> None:
        self.header = Header(frame_id=frame_id)
        self.tip = PoseWithCovarianceStamped(header=self.header)
        self.backbone = PoseArray(header=self.header, poses=[Pose() for _ in range(n_frames)])
        self.names = list(names)
        self.state = state_array(np.zeros(len(names)), np.zeros((len(names), len(names))), self.names)

    def update(self, t_ns: int, tip: Array, tip_cov: Array, frames: Array, mean: Array, cov: Array) -> None:
        """Set every message to one estimate (stamp ``t_ns``, its tip, backbone frames, state)."""
        self.header.stamp = stamp(t_ns)
        set_pose(self.tip.pose.pose, tip[:3, 3].tolist(), quaternion_xyzw(tip[:3, :3]).tolist())
        self.tip.pose.covariance = np.ascontiguousarray(tip_cov, dtype=float).reshape(36)
        for p, a, b in zip(self.backbone.poses, frames[:, :3, 3].tolist(), quaternion_xyzw(frames[:, :3, :3]).tolist()):
            set_pose(p, a, b)
        self.state.data = _doubles(np.concatenate([mean, np.asarray(cov).ravel()]))


def set_pose(pose: Pose, p: list[float], q: list[float]) -> None:
    """Set a ``Pose`` in place from a position and a quaternion ``xyzw``."""
    pose.position.x, pose.position.y, pose.position.z = p
    o = pose.orientation
    o.x, o.y, o.z, o.w = q


def transforms(t_ns: int, edges: list[tuple[str, str]], T: Array) -> list[TransformStamped]:
    """One ``TransformStamped`` per ``(parent, child)`` edge with its transform (K, 4, 4)."""
    q = quaternion_xyzw(T[:, :3, :3]).tolist()
    p = T[:, :3, 3].tolist()
    st = stamp(t_ns)
    return [TransformStamped(header=Header(stamp=st, frame_id=parent), child_frame_id=child,
                             transform=Transform(translation=Vector3(x=a[0], y=a[1], z=a[2]),
                                                 rotation=Quaternion(x=b[0], y=b[1], z=b[2], w=b[3])))
            for (parent, child), a, b in zip(edges, p, q)]


def joint_state(m: Measurement, frame_id: str = "") -> JointState:
    """A sensor message of a :class:`Measurement` (positions only)."""
    return JointState(header=header(m.t_ns, frame_id), name=list(m.readings),
                      position=_doubles(np.fromiter(m.readings.values(), dtype=float, count=len(m.readings))))


def measurement(msg: Any, kind: str, receive_ns: int) -> Measurement:
    """A :class:`Measurement` of a ``JointState``; the stamp is ``header.stamp``, or ``receive_ns``
    where it is zero (as in bags).  ``BadMessage`` when names and positions differ in number."""
    names = list(msg.name)
    pos = list(msg.position)
    if len(names) != len(pos):
        raise BadMessage(f"{len(names)} names but {len(pos)} positions")
    t = stamp_ns(msg.header.stamp)
    return Measurement(t if t != 0 else int(receive_ns), kind, dict(zip(names, (float(v) for v in pos))))
