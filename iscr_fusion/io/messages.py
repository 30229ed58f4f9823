"""The messages of the bags iscr-fusion writes (``datasets/README.md`` sections 3, 4 and 8).

Their types (:data:`DEFINITIONS`) make the type store of a bag being written (:func:`typestore`):
the definitions of the types written, and nothing else, so that writing a bag loads no other
(rosbags' ROS 2 Humble store defines some 150, built on the stores of four earlier
distributions; its definitions of these types are the same, tested).  Two ways to make the
messages:

* :class:`MessageBuilder`: rosbags message objects from one type store (``header``,
  ``joint_state``, ``pose_stamped``, ...; ROS 1 headers carry the writer's running ``seq``), for
  a message written once or by hand (tests, the robot description);
* :class:`EstimateEncoder`: the estimate topics of section 4 (``/iscr/estimate/tip``,
  ``/backbone``, ``/state``) of a chunk of estimates as bytes, each topic's messages of the chunk
  filled into one byte array from the estimates' pose rows, covariances and states
  (:class:`iscr_fusion.io.wire.Layout`), byte-identical to rosbags' serialisers (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .._typing import Array, IntArray
from ..estimation.types import Estimate
from ..kinematics.lie import quaternion_xyzw
from . import wire

DEFINITIONS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/msg/String": "string data\n",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/msg/MultiArrayLayout": "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/Float64MultiArray": "std_msgs/MultiArrayLayout layout\nfloat64[] data\n",
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
                                  "float64[] effort\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    "geometry_msgs/msg/PoseArray": "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n",
    "geometry_msgs/msg/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n",
    "geometry_msgs/msg/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
                                          "geometry_msgs/Transform transform\n",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}
"""ROS 2 ``.msg`` definitions of every type the bag writers write (and their field types).  ROS 1
differs in ``std_msgs/msg/Header`` only, which starts with :data:`ROS1_HEADER_SEQ`."""
ROS1_HEADER_SEQ = "uint32 seq\n"


def typestore(ros1: bool) -> Any:
    """A rosbags type store holding :data:`DEFINITIONS` (ROS 1 or ROS 2 flavour); more types can be
    added with its ``register``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for name, text in DEFINITIONS.items():
        types |= get_types_from_msg(ROS1_HEADER_SEQ + text if ros1 and name == "std_msgs/msg/Header" else text, name)
    store.register(types)
    return store


class MessageBuilder:
    """rosbags message objects of one type store (``ts``; its classes in ``T``).

    ``ros1``: ROS 1 messages (headers carry ``seq``, counted per topic by :meth:`next_seq`, as a
    ROS 1 publisher numbers its messages), else ROS 2.
    """

    def __init__(self, ts: Any, ros1: bool) -> None:
        self.ts = ts
        self.T = ts.types
        self._ros1 = ros1
        self._seqs: dict[str, int] = {}

    @property
    def ros1(self) -> bool:
        """Whether messages are serialised for ROS 1 (else CDR)."""
        return self._ros1

    def seq(self, topic: str = "") -> int:
        """The ``seq`` of the last ROS 1 header on ``topic`` (0 before the first)."""
        return self._seqs.get(topic, 0)

    def next_seq(self, topic: str = "") -> int:
        """The ``seq`` of the next ROS 1 header on ``topic`` (1, 2, ... per topic; 0 for ROS 2, whose
        headers have none)."""
        if not self._ros1:
            return 0
        self._seqs[topic] = self._seqs.get(topic, 0) + 1
        return self._seqs[topic]

    def take_seqs(self, n: int, topic: str = "") -> IntArray:
        """The ``seq`` of the next ``n`` ROS 1 headers on ``topic``, in order (zeros for ROS 2)."""
        if not self._ros1:
            return np.zeros(n, dtype=np.int64)
        last = self._seqs.get(topic, 0)
        out = np.arange(last + 1, last + 1 + n, dtype=np.int64)
        self._seqs[topic] = last + n
        return out

    def header(self, t_ns: int, frame_id: str, topic: str = "") -> Any:
        """A ``std_msgs/msg/Header`` stamped ``t_ns`` (in ROS 1 numbered on ``topic``)."""
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self._ros1:
            return self.T["std_msgs/msg/Header"](seq=self.next_seq(topic), stamp=stamp, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def joint_state(self, t_ns: int, names: list[str], positions: Array, frame_id: str = "", topic: str = "") -> Any:
        """A ``sensor_msgs/msg/JointState`` with positions only (``topic``: where its ROS 1 ``seq`` counts)."""
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(t_ns, frame_id, topic), name=list(names), position=np.asarray(positions, dtype=float),
            velocity=np.zeros(0), effort=np.zeros(0))

    def pose(self, T: Array) -> Any:
        """A ``geometry_msgs/msg/Pose`` from a 4x4 transform."""
        q = quaternion_xyzw(T[:3, :3])
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                               w=float(q[3])))

    def pose_stamped(self, t_ns: int, frame_id: str, T: Array, topic: str = "") -> Any:
        """A ``geometry_msgs/msg/PoseStamped``."""
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns, frame_id, topic), pose=self.pose(T))

    def pose_array(self, t_ns: int, frame_id: str, frames: Array, topic: str = "") -> Any:
        """A ``geometry_msgs/msg/PoseArray`` of frames (N, 4, 4)."""
        P, Pt, Qt = self.T["geometry_msgs/msg/Pose"], self.T["geometry_msgs/msg/Point"], \
            self.T["geometry_msgs/msg/Quaternion"]
        rows = wire.matrices_to_poses(np.asarray(frames, dtype=float).reshape(-1, 4, 4)).tolist()
        return self.T["geometry_msgs/msg/PoseArray"](
            header=self.header(t_ns, frame_id, topic),
            poses=[P(position=Pt(x=r[0], y=r[1], z=r[2]), orientation=Qt(x=r[3], y=r[4], z=r[5], w=r[6]))
                   for r in rows])

    def pose_with_covariance(self, t_ns: int, frame_id: str, T: Array, cov: Array, topic: str = "") -> Any:
        """A ``geometry_msgs/msg/PoseWithCovarianceStamped`` (covariance 6x6 row-major)."""
        return self.T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.header(t_ns, frame_id, topic),
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(T),
                                                                covariance=np.asarray(cov, dtype=float).reshape(36)))

    def float_array(self, labels_sizes: list[tuple[str, int]], data: Array) -> Any:
        """A ``std_msgs/msg/Float64MultiArray`` with one dimension per ``(label, size)``."""
        dims = [self.T["std_msgs/msg/MultiArrayDimension"](label=lab, size=int(n), stride=int(n))
                for lab, n in labels_sizes]
        return self.T["std_msgs/msg/Float64MultiArray"](
            layout=self.T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
            data=np.asarray(data, dtype=float))


class EstimateEncoder:
    """The section-4 messages of chunks of estimates, as bytes (see the module docstring).

    ``base_frame``: every header's ``frame_id``; ``ros1``: ROS 1 serialisation, else CDR.  The
    layouts are made once per message shape (backbone length, state size) and reused.
    """

    def __init__(self, base_frame: str, ros1: bool) -> None:
        self.base_frame = base_frame
        self.ros1 = ros1
        self.tip_layout = wire.pose_with_covariance_layout(base_frame, ros1)
        self._backbone: dict[int, wire.Layout] = {}
        self._state: dict[int, wire.Layout] = {}

    def tips(self, t_ns: IntArray, chunk: Sequence[Estimate], rows: Array, seqs: IntArray) -> list[bytes]:
        """``geometry_msgs/msg/PoseWithCovarianceStamped`` of the tips: pose rows (M, 7), the
        estimates' 6x6 tip covariances, header ``seqs`` (M,)."""
        cov = np.stack([np.asarray(e.tip_cov, dtype=float).reshape(36) for e in chunk])
        return self.tip_layout.encode(t_ns, np.concatenate([rows, cov], axis=1), seqs[:, None])

    def backbones(self, t_ns: IntArray, rows: list[Array], seqs: IntArray) -> list[bytes]:
        """``geometry_msgs/msg/PoseArray`` of the backbones: one (N_i, 7) row block per estimate;
        the estimates with one backbone length are encoded together."""
        out: list[bytes] = [b""] * len(rows)
        sizes = np.array([len(r) for r in rows])
        for n in np.unique(sizes).tolist():
            idx = np.flatnonzero(sizes == n)
            layout = self._backbone.get(n)
            if layout is None:
                layout = self._backbone[n] = wire.pose_array_layout(self.base_frame, n, self.ros1)
            values = np.stack([rows[i] for i in idx]).reshape(len(idx), -1)
            for i, data in zip(idx.tolist(), layout.encode(t_ns[idx], values, seqs[idx, None])):
                out[i] = data
        return out

    def states(self, chunk: Sequence[Estimate]) -> list[bytes]:
        """``std_msgs/msg/Float64MultiArray`` of the estimation states: dimensions ``state`` (k)
        and ``covariance`` (k * k), data the mean then the row-major covariance."""
        out: list[bytes] = [b""] * len(chunk)
        sizes = np.array([len(e.mean) for e in chunk])
        for k in np.unique(sizes).tolist():
            idx = np.flatnonzero(sizes == k)
            layout = self._state.get(k)
            if layout is None:
                layout = self._state[k] = wire.float64_array_layout([("state", k), ("covariance", k * k)],
                                                                    k + k * k, self.ros1)
            values = np.stack([np.concatenate([np.asarray(chunk[i].mean, dtype=float).ravel(),
                                               np.asarray(chunk[i].cov, dtype=float).ravel()]) for i in idx.tolist()])
            for i, data in zip(idx.tolist(), layout.encode(np.zeros(len(idx), dtype=np.int64), values)):
                out[i] = data
        return out
