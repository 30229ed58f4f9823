"""The wire formats of the messages iscr-fusion reads and writes, decoded and encoded in numpy.

ROS 2 bags hold CDR (little-endian XCDR1: a 4-byte encapsulation header, then every primitive
aligned to its size from the end of that header; strings as ``uint32`` length with the NUL,
sequences as ``uint32`` count then the elements, aligned only when there are any); ROS 1
bags hold the ROS 1 serialisation (packed, strings without NUL, ``Header`` with ``seq``).
Poses are seven ``float64`` in a row (position x y z, quaternion x y z w), so a pose array is
one ``numpy.frombuffer`` and one ``tobytes`` however many poses it holds: no per-pose Python
objects.  The bytes written are those rosbags' serialisers write (tested), and what is read
equals rosbags' deserialisers (tested); any other message type goes through rosbags.

Types: ``sensor_msgs/msg/JointState``, ``geometry_msgs/msg/PoseStamped``,
``geometry_msgs/msg/PoseArray``, ``geometry_msgs/msg/PoseWithCovarianceStamped``,
``std_msgs/msg/Float64MultiArray``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._typing import Array, IntArray
from ..kinematics.lie import quaternion_xyzw, rotation_from_quaternion

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
CDR_LE = b"\x00\x01\x00\x00"
"""Encapsulation header of little-endian CDR (written; big-endian CDR, ``00 00``, is read too)."""
CDR_BE = b"\x00\x00\x00\x00"

_U32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}
_TIME1 = struct.Struct("<III")  # ROS 1 header: seq, sec, nsec
_TIME2 = {"<": struct.Struct("<iI"), ">": struct.Struct(">iI")}  # ROS 2 stamp: sec, nanosec


class WireError(ValueError):
    """A message that does not parse as its type."""


class _In:
    """A read cursor over one serialised message."""

    __slots__ = ("buf", "end", "pos", "ros1")

    def __init__(self, raw: bytes | memoryview, ros1: bool) -> None:
        self.buf = raw
        self.ros1 = ros1
        self.pos = 0 if ros1 else 4
        self.end = "<"
        if not ros1:
            head = bytes(raw[:4])
            if head == CDR_BE:
                self.end = ">"
            elif head != CDR_LE:
                raise WireError(f"unsupported CDR encapsulation {head.hex()}")

    def align(self, n: int) -> None:
        if not self.ros1:
            self.pos = 4 + (self.pos - 4 + n - 1) // n * n

    def u32(self) -> int:
        self.align(4)
        (v,) = _U32[self.end].unpack_from(self.buf, self.pos)
        self.pos += 4
        return int(v)

    def string(self) -> str:
        n = self.u32()
        end = self.pos + n
        if end > len(self.buf):
            raise WireError("string runs past the end")
        s = bytes(self.buf[self.pos:end if self.ros1 else end - 1]).decode()
        self.pos = end
        return s

    def f64(self, count: int) -> Array:
        if count == 0:
            return np.zeros(0)
        self.align(8)
        if self.pos + 8 * count > len(self.buf):
            raise WireError("array runs past the end")
        out = np.frombuffer(self.buf, dtype=self.end + "f8", count=count, offset=self.pos)
        self.pos += 8 * count
        return out if self.end == "<" else out.astype(float)

    def header(self) -> tuple[int, str]:
        """``std_msgs/Header``: (stamp [ns], frame_id)."""
        if self.ros1:
            _seq, sec, nsec = _TIME1.unpack_from(self.buf, self.pos)
            self.pos += 12
        else:
            sec, nsec = _TIME2[self.end].unpack_from(self.buf, self.pos)
            self.pos += 8
        return int(sec) * 1_000_000_000 + int(nsec), self.string()


class _Out:
    """A write cursor building one serialised message."""

    __slots__ = ("buf", "ros1")

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.buf = bytearray() if ros1 else bytearray(CDR_LE)

    def align(self, n: int) -> None:
        if not self.ros1:
            pad = (-(len(self.buf) - 4)) % n
            if pad:
                self.buf += bytes(pad)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32["<"].pack(v)

    def string(self, s: str) -> None:
        b = s.encode()
        if self.ros1:
            self.u32(len(b))
            self.buf += b
        else:
            self.u32(len(b) + 1)
            self.buf += b + b"\x00"

    def f64(self, values: Array, counted: bool = True) -> None:
        v = np.ascontiguousarray(values, dtype="<f8").ravel()
        if counted:
            self.u32(len(v))
        if len(v):
            self.align(8)
            self.buf += v.tobytes()

    def header(self, t_ns: int, frame_id: str, seq: int = 0) -> None:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        if self.ros1:
            self.buf += _TIME1.pack(seq & 0xFFFFFFFF, sec, nsec)
        else:
            self.buf += _TIME2["<"].pack(sec, nsec)
        self.string(frame_id)


# ----------------------------------------------------------------------------- poses <-> matrices


def poses_to_matrices(poses: Array) -> Array:
    """(N, 7) rows ``[x y z qx qy qz qw]`` -> (N, 4, 4) transforms (quaternions normalised)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 7)
    T = np.zeros((len(poses), 4, 4))
    T[:, :3, :3] = rotation_from_quaternion(poses[:, 3:]) if len(poses) else np.zeros((0, 3, 3))
    T[:, :3, 3] = poses[:, :3]
    T[:, 3, 3] = 1.0
    return T


def matrices_to_poses(T: Array) -> Array:
    """(..., 4, 4) transforms -> (..., 7) rows ``[x y z qx qy qz qw]`` (``w >= 0``)."""
    T = np.asarray(T, dtype=float)
    out = np.empty(T.shape[:-2] + (7,))
    out[..., :3] = T[..., :3, 3]
    out[..., 3:] = quaternion_xyzw(T[..., :3, :3]) if T.size else np.zeros(T.shape[:-2] + (4,))
    return out


# ----------------------------------------------------------------------------- decoding


@dataclass(frozen=True)
class JointStateData:
    """A decoded ``sensor_msgs/JointState``: stamp [ns], names and positions (velocity, effort skipped)."""

    stamp_ns: int
    frame_id: str
    names: list[str]
    position: Array


_NAMES_CACHE: dict[bytes, list[str]] = {}
NAMES_CACHE_SIZE = 1024
"""Distinct name lists (as raw bytes) a process keeps decoded: a topic repeats the same names."""
_LAST_NAMES: dict[tuple[bool, str, int, int], bytes] = {}
"""The names bytes last decoded per (ROS 1, byte order, alignment offset, count): the same bytes at
the same alignment parse to the same names, so a message repeating them is not walked name by name."""


def decode_joint_state(raw: bytes | memoryview, ros1: bool) -> JointStateData:
    """Decode a ``sensor_msgs/msg/JointState`` (names, positions; velocity and effort are not read)."""
    r = _In(raw, ros1)
    try:
        t, frame = r.header()
        count = r.u32()
        start = r.pos
        buf, pos, unpack = r.buf, start, _U32[r.end].unpack_from
        layout = (ros1, r.end, start % 4, count)
        key = _LAST_NAMES.get(layout)
        if key is not None and buf[start:start + len(key)] == key:
            pos = start + len(key)
        else:
            for _ in range(count):  # skip over the names: their bytes are the cache key
                if not ros1:
                    pos = 4 + (pos - 4 + 3) // 4 * 4
                pos += 4 + unpack(buf, pos)[0]
            if pos > len(buf):
                raise WireError("names run past the end")
            key = bytes(buf[start:pos])
            if len(_LAST_NAMES) >= NAMES_CACHE_SIZE:
                _LAST_NAMES.clear()
            _LAST_NAMES[layout] = key
        names = _NAMES_CACHE.get(key)
        if names is None:
            names = [r.string() for _ in range(count)]
            if len(_NAMES_CACHE) >= NAMES_CACHE_SIZE:
                _NAMES_CACHE.clear()
            _NAMES_CACHE[key] = names
        r.pos = pos
        pos_values = r.f64(r.u32())
    except (struct.error, UnicodeDecodeError) as exc:
        raise WireError(f"damaged JointState ({exc})") from None
    return JointStateData(t, frame, list(names), pos_values)


def decode_pose_stamped(raw: bytes | memoryview, ros1: bool) -> tuple[int, Array]:
    """``geometry_msgs/msg/PoseStamped`` -> (stamp [ns], 4x4 pose)."""
    r = _In(raw, ros1)
    try:
        t, _ = r.header()
        return t, poses_to_matrices(r.f64(7))[0]
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"damaged PoseStamped ({exc})") from None


def decode_pose_array(raw: bytes | memoryview, ros1: bool) -> tuple[int, Array]:
    """``geometry_msgs/msg/PoseArray`` -> (stamp [ns], (N, 4, 4) poses), in one vectorised conversion."""
    r = _In(raw, ros1)
    try:
        t, _ = r.header()
        n = r.u32()
        return t, poses_to_matrices(r.f64(7 * n))
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"damaged PoseArray ({exc})") from None


def decode_pose_with_covariance(raw: bytes | memoryview, ros1: bool) -> tuple[int, Array, Array]:
    """``geometry_msgs/msg/PoseWithCovarianceStamped`` -> (stamp [ns], 4x4 pose, 6x6 covariance)."""
    r = _In(raw, ros1)
    try:
        t, _ = r.header()
        pose = poses_to_matrices(r.f64(7))[0]
        return t, pose, r.f64(36).reshape(6, 6).copy()
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"damaged PoseWithCovarianceStamped ({exc})") from None


def decode_float64_array(raw: bytes | memoryview, ros1: bool) -> tuple[list[tuple[str, int]], Array]:
    """``std_msgs/msg/Float64MultiArray`` -> ([(label, size)], data)."""
    r = _In(raw, ros1)
    try:
        dims = []
        for _ in range(r.u32()):
            label = r.string()
            size = r.u32()
            r.u32()  # stride
            dims.append((label, size))
        r.u32()  # data_offset
        return dims, r.f64(r.u32()).copy()
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"damaged Float64MultiArray ({exc})") from None


# ----------------------------------------------------------------------------- encoding
#
# Each message type's layout is written once, as a function filling a write cursor: the
# one-message encoders run it with the values, and :class:`Layout` runs it once with zeros to
# find where the stamps, sequence numbers and values of every message of that shape go.


def _joint_state(w: _Out, t_ns: int, frame_id: str, names: list[str], position: Array, seq: int) -> None:
    w.header(t_ns, frame_id, seq)
    w.u32(len(names))
    for n in names:
        w.string(n)
    w.f64(position)
    w.u32(0)
    w.u32(0)


def _pose_stamped(w: _Out, t_ns: int, frame_id: str, pose: Array, seq: int) -> None:
    w.header(t_ns, frame_id, seq)
    w.f64(pose, counted=False)


def _pose_array(w: _Out, t_ns: int, frame_id: str, poses: Array, seq: int) -> None:
    w.header(t_ns, frame_id, seq)
    p = np.asarray(poses, dtype=float).reshape(-1, 7)
    w.u32(len(p))
    w.f64(p, counted=False)


def _pose_with_covariance(w: _Out, t_ns: int, frame_id: str, pose: Array, cov: Array, seq: int) -> None:
    w.header(t_ns, frame_id, seq)
    w.f64(pose, counted=False)
    w.f64(np.asarray(cov, dtype=float).reshape(36), counted=False)


def _float64_array(w: _Out, labels_sizes: list[tuple[str, int]], data: Array) -> None:
    w.u32(len(labels_sizes))
    for label, n in labels_sizes:
        w.string(label)
        w.u32(int(n))
        w.u32(int(n))
    w.u32(0)  # data_offset
    w.f64(data)


def _tf_message(w: _Out, t_ns: int, edges: list[tuple[str, str]], poses: Array, seqs: list[int] | None) -> None:
    p = np.asarray(poses, dtype=float).reshape(-1, 7)
    w.u32(len(edges))
    for k, ((parent, child), row) in enumerate(zip(edges, p)):
        w.header(t_ns, parent, seqs[k] if seqs is not None else 0)
        w.string(child)
        w.f64(row, counted=False)


def encode_joint_state(t_ns: int, frame_id: str, names: list[str], position: Array, ros1: bool,
                       seq: int = 0) -> bytes:
    """A ``sensor_msgs/msg/JointState`` with positions only (empty velocity and effort)."""
    w = _Out(ros1)
    _joint_state(w, t_ns, frame_id, names, position, seq)
    return bytes(w.buf)


def encode_pose_stamped(t_ns: int, frame_id: str, pose: Array, ros1: bool, seq: int = 0) -> bytes:
    """A ``geometry_msgs/msg/PoseStamped`` from a 7-vector ``[x y z qx qy qz qw]``."""
    w = _Out(ros1)
    _pose_stamped(w, t_ns, frame_id, pose, seq)
    return bytes(w.buf)


def encode_pose_array(t_ns: int, frame_id: str, poses: Array, ros1: bool, seq: int = 0) -> bytes:
    """A ``geometry_msgs/msg/PoseArray`` from (N, 7) pose rows, in one ``tobytes``."""
    w = _Out(ros1)
    _pose_array(w, t_ns, frame_id, poses, seq)
    return bytes(w.buf)


def encode_pose_with_covariance(t_ns: int, frame_id: str, pose: Array, cov: Array, ros1: bool,
                                seq: int = 0) -> bytes:
    """A ``geometry_msgs/msg/PoseWithCovarianceStamped`` (covariance 6x6, row-major)."""
    w = _Out(ros1)
    _pose_with_covariance(w, t_ns, frame_id, pose, cov, seq)
    return bytes(w.buf)


def encode_float64_array(labels_sizes: list[tuple[str, int]], data: Array, ros1: bool) -> bytes:
    """A ``std_msgs/msg/Float64MultiArray`` with one dimension per ``(label, size)`` (stride = size)."""
    w = _Out(ros1)
    _float64_array(w, labels_sizes, data)
    return bytes(w.buf)


def encode_tf_message(t_ns: int, edges: list[tuple[str, str]], poses: Array, ros1: bool,
                      seqs: list[int] | None = None) -> bytes:
    """A ``tf2_msgs/msg/TFMessage``: one ``geometry_msgs/TransformStamped`` per ``(parent, child)``
    edge, all stamped ``t_ns``, with (K, 7) pose rows ``[x, y, z, qx, qy, qz, qw]`` as the
    translation and rotation; ``seqs`` the ROS 1 header sequence numbers (one per transform)."""
    w = _Out(ros1)
    _tf_message(w, t_ns, edges, poses, seqs)
    return bytes(w.buf)


# ----------------------------------------------------------------------------- many messages at once


class _Marks(_Out):
    """A write cursor that also notes where each header's stamp and seq and each float64 value go."""

    __slots__ = ("seqs", "stamps", "values")

    def __init__(self, ros1: bool) -> None:
        super().__init__(ros1)
        self.stamps: list[int] = []
        self.seqs: list[int] = []
        self.values: list[tuple[int, int]] = []  # (first byte, count) of each run of float64

    def f64(self, values: Array, counted: bool = True) -> None:
        v = np.asarray(values, dtype=float).ravel()
        if counted:
            self.u32(len(v))
        if len(v):
            self.align(8)
            self.values.append((len(self.buf), len(v)))
            self.buf += bytes(8 * len(v))

    def header(self, t_ns: int, frame_id: str, seq: int = 0) -> None:
        if self.ros1:
            self.seqs.append(len(self.buf))
            self.stamps.append(len(self.buf) + 4)
            self.buf += bytes(12)
        else:
            self.stamps.append(len(self.buf))
            self.buf += bytes(8)
        self.string(frame_id)


def _byte_indexes(starts: list[int], width: int) -> IntArray:
    return (np.asarray(starts, dtype=np.int64)[:, None] + np.arange(width)).ravel()


@dataclass(frozen=True)
class Layout:
    """Where the variable bytes of every message of one shape sit (its strings, sequence lengths
    and frame names fixed): each header's stamp (``sec``, ``nanosec``: 8 bytes) and, in ROS 1,
    its ``seq`` (4 bytes), and each ``float64`` value (8 bytes), as byte indexes into a message
    whose every such field is zero (:attr:`template`).

    :meth:`encode` then writes M messages of that shape as one (M, L) byte array filled by
    three fancy-indexed assignments, instead of field by field through Python: the bytes are
    those of the one-message encoders (tested).  Built with :func:`pose_array_layout`,
    :func:`pose_with_covariance_layout`, :func:`float64_array_layout`, :func:`tf_layout`.
    """

    ros1: bool
    template: NDArray[np.uint8]
    stamp_at: IntArray
    seq_at: IntArray
    value_at: IntArray

    @classmethod
    def of(cls, w: _Marks) -> Layout:
        """The layout noted by a :class:`_Marks` cursor that ran a message's structure."""
        value_at = np.concatenate([_byte_indexes([s], 8 * c) for s, c in w.values]) if w.values \
            else np.zeros(0, dtype=np.int64)
        return cls(w.ros1, np.frombuffer(bytes(w.buf), dtype=np.uint8), _byte_indexes(w.stamps, 8),
                   _byte_indexes(w.seqs, 4), value_at)

    @property
    def n_headers(self) -> int:
        """Headers per message."""
        return len(self.stamp_at) // 8

    @property
    def n_values(self) -> int:
        """``float64`` values per message."""
        return len(self.value_at) // 8

    def encode(self, t_ns: IntArray, values: Array, seqs: IntArray | None = None) -> list[bytes]:
        """M messages: every header stamped ``t_ns[i]`` [ns] (M,), the float64 values of message
        ``i`` from ``values[i]`` (M, :attr:`n_values`) in the order the one-message encoder writes
        them, and (ROS 1) the header sequence numbers ``seqs`` (M, :attr:`n_headers`)."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        m = len(t)
        buf = np.empty((m, len(self.template)), dtype=np.uint8)
        buf[:] = self.template
        if len(self.value_at):
            v = np.ascontiguousarray(values, dtype="<f8").reshape(m, self.n_values)
            buf[:, self.value_at] = v.view(np.uint8)
        h = self.n_headers
        if h:
            sec, nsec = np.divmod(t, 1_000_000_000)
            lo, hi = (0, 1 << 32) if self.ros1 else (-(1 << 31), 1 << 31)
            if m and (sec.min() < lo or sec.max() >= hi):
                raise WireError(f"a stamp is outside the {'uint32' if self.ros1 else 'int32'} seconds of a header")
            stamp = np.empty((m, 2), dtype="<u4")
            stamp[:, 0] = sec.astype(np.uint32) if self.ros1 else sec.astype(np.int32).view(np.uint32)
            stamp[:, 1] = nsec
            buf[:, self.stamp_at] = np.tile(stamp.view(np.uint8), (1, h))
            if self.ros1:
                s = np.zeros((m, h), dtype=np.int64) if seqs is None else np.asarray(seqs, dtype=np.int64).reshape(m, h)
                buf[:, self.seq_at] = (s & 0xFFFFFFFF).astype("<u4").view(np.uint8)
        return [row.tobytes() for row in buf]


def pose_array_layout(frame_id: str, n_poses: int, ros1: bool) -> Layout:
    """:class:`Layout` of a ``geometry_msgs/msg/PoseArray`` of ``n_poses`` poses (values: the (N, 7) rows)."""
    w = _Marks(ros1)
    _pose_array(w, 0, frame_id, np.zeros((n_poses, 7)), 0)
    return Layout.of(w)


def pose_with_covariance_layout(frame_id: str, ros1: bool) -> Layout:
    """:class:`Layout` of a ``geometry_msgs/msg/PoseWithCovarianceStamped`` (values: the pose row, then
    the 36 covariance entries)."""
    w = _Marks(ros1)
    _pose_with_covariance(w, 0, frame_id, np.zeros(7), np.zeros(36), 0)
    return Layout.of(w)


def float64_array_layout(labels_sizes: list[tuple[str, int]], n_values: int, ros1: bool) -> Layout:
    """:class:`Layout` of a ``std_msgs/msg/Float64MultiArray`` with these dimensions and ``n_values`` data."""
    w = _Marks(ros1)
    _float64_array(w, labels_sizes, np.zeros(n_values))
    return Layout.of(w)


def tf_layout(edges: list[tuple[str, str]], ros1: bool) -> Layout:
    """:class:`Layout` of a ``tf2_msgs/msg/TFMessage`` of these ``(parent, child)`` edges (values: the
    (K, 7) pose rows; one header, so one seq, per transform)."""
    w = _Marks(ros1)
    _tf_message(w, 0, edges, np.zeros((len(edges), 7)), None)
    return Layout.of(w)
