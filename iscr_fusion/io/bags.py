"""Bags in and out (``datasets/README.md`` sections 3 and 4), with rosbags.

Reading: ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap) through ``AnyReader``.
Messages of the strings and joints topics become :class:`Measurement` s (integer-ns stamps
from ``header.stamp``, the receive time where the stamp is zero), merged in time order.

Writing: every bag is written to a temporary path beside the target and moved into place
only when complete; an existing output is refused unless ``force``; a failed run leaves no
partial file.  The input is only ever opened for reading.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Protocol

import numpy as np

from .._typing import Array, IntArray
from ..conventions import (
    DEFAULT_TOPICS,
    EST_BACKBONE,
    EST_STATE,
    EST_TIP,
    STORAGES,
    TRUTH_BACKBONE,
    TRUTH_STATE,
    TRUTH_TIP,
)
from ..errors import BagError
from ..estimation.types import Estimate, EstimateTrack, Measurement, strings_of
from ..kinematics.lie import quaternion_xyzw, rotation_from_quaternion
from ..kinematics.robot import Robot
from .checks import (
    ESTIMATE_TYPES,
    JOINT_STATE,
    TRUTH_TYPES,
    audit_stamps,
    check_bag_path,
    check_topic_types,
    damaged_bag_errors,
)

ROS2_BAG_VERSION: Literal[9] = 9
"""rosbag2 metadata version written."""


@dataclass
class Recording:
    """Everything read from a bag.

    Attributes
    ----------
    measurements : strings and joints messages, in time order (stable for equal stamps).
    unknown_names : name -> count of readings whose name the description does not have.
    truth_tip : ``t_ns -> 4x4`` truth tip poses (simulated bags).
    truth_backbone : ``t_ns -> (N, 4, 4)`` truth backbone frames.
    faults : counts of the stamp policy (:func:`~iscr_fusion.io.checks.audit_stamps`).
    """

    path: Path
    measurements: list[Measurement] = field(default_factory=list)
    unknown_names: dict[str, int] = field(default_factory=dict)
    truth_tip: dict[int, Array] = field(default_factory=dict)
    truth_backbone: dict[int, Array] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)

    @property
    def strings(self) -> list[Measurement]:
        """The strings messages only."""
        return strings_of(self.measurements)


def _stamp_ns(msg: Any, t_bag: int) -> int:
    if not hasattr(msg, "header"):  # a custom strings message without a header
        return int(t_bag)
    st = msg.header.stamp
    t = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return t if t != 0 else int(t_bag)


def _pose_matrix(p: Any) -> Array:
    T = np.eye(4)
    q = p.orientation
    T[:3, :3] = rotation_from_quaternion(np.array([q.x, q.y, q.z, q.w]))
    T[:3, 3] = [p.position.x, p.position.y, p.position.z]
    return T


@dataclass(frozen=True)
class CustomStrings:
    """A user-defined strings message: its ``.msg`` definition and which fields hold what.

    ``values_field`` holds the readings [m] (a float array); ``names_field``, if given, the
    string names (a string array), else the values are in the description's string order.
    """

    msgtype: str
    definition: str
    values_field: str
    names_field: str | None = None

    @classmethod
    def from_file(cls, path: str | Path, msgtype: str, values_field: str,
                  names_field: str | None = None) -> CustomStrings:
        """Read a ``.msg`` file (``BagError`` if unreadable or invalid)."""
        from rosbags.typesys import get_types_from_msg
        try:
            text = Path(path).read_text()
            fields = get_types_from_msg(text, msgtype)
        except OSError as exc:
            raise BagError(f"{path}: cannot read message definition ({exc.strerror or exc})") from None
        except Exception as exc:  # rosbags raises its own parser errors
            raise BagError(f"{path}: invalid message definition for {msgtype} ({exc})") from None
        names = {f[0] for f in fields[msgtype][1]}
        for f in (values_field, names_field):
            if f is not None and f not in names:
                raise BagError(f"{path}: {msgtype} has no field {f!r} (fields: {', '.join(sorted(names))})")
        return cls(msgtype, text, values_field, names_field)


def _open_reader(path: Path, custom: CustomStrings | None = None) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    check_bag_path(path)
    store = get_typestore(Stores.ROS2_HUMBLE)
    if custom is not None:
        store.register(get_types_from_msg(custom.definition, custom.msgtype))
    return AnyReader([path], default_typestore=store)


def _reader_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as R1
    from rosbags.rosbag2 import ReaderError as R2
    return (AnyReaderError, R1, R2, FileNotFoundError, UnicodeDecodeError, KeyError, ValueError,
            OSError, AssertionError, IndexError, EOFError) + damaged_bag_errors()


@contextmanager
def _reading(path: Path, custom: CustomStrings | None = None) -> Iterator[Any]:
    """An open ``AnyReader``; every failure of a missing or damaged bag becomes one :class:`BagError`."""
    try:
        with _open_reader(path, custom) as reader:
            yield reader
    except BagError:
        raise
    except _reader_errors() as exc:
        text = str(exc).strip().splitlines()
        raise BagError(f"{path}: cannot read bag ({type(exc).__name__}: {text[0] if text else 'damaged'})") from None


def read_recording(path: str | Path, sensor_names: set[str], strings_topic: str = DEFAULT_TOPICS["strings"],
                   joints_topic: str = DEFAULT_TOPICS["joints"], start_ns: int | None = None,
                   end_ns: int | None = None, relative_window: bool = True,
                   custom: CustomStrings | None = None, string_order: list[str] | None = None,
                   require_sensors: bool = True) -> Recording:
    """Read the sensor and truth messages of a bag.

    Parameters
    ----------
    path : ROS 1 ``.bag`` file or ROS 2 bag folder.
    sensor_names : names the description knows (strings, tendons, joints); others are counted.
    start_ns, end_ns : time window [ns]; relative to the bag's first message when
        ``relative_window`` (as ``--start/--end`` seconds on the command line), else absolute.
    custom : a user-defined strings message (its type on the strings topic); ``string_order`` are
        the string names in description order, for messages without a names field.
    require_sensors : refuse a bag with neither sensor topic (off to read truth topics only).

    Raises
    ------
    BagError
        for a missing or damaged bag, or one with neither sensor topic.
    """
    path = Path(path)
    rec = Recording(path)
    wanted = {strings_topic: "strings", joints_topic: "joints", TRUTH_TIP: "tip", TRUTH_BACKBONE: "backbone"}
    with _reading(path, custom) as reader:
        rec.topics = {c.topic: c.msgtype for c in reader.connections}
        conns = [c for c in reader.connections if c.topic in wanted]
        sensor = {JOINT_STATE} | ({custom.msgtype} if custom else set())
        check_topic_types(path, conns, {strings_topic: sensor, joints_topic: {JOINT_STATE}} | TRUTH_TYPES)
        if require_sensors and not any(wanted[c.topic] in ("strings", "joints") for c in conns):
            raise BagError(f"{path}: has neither {strings_topic} nor {joints_topic} "
                           f"(topics: {', '.join(sorted(rec.topics)) or 'none'})")
        t_first = reader.start_time
        lo = hi = None
        if start_ns is not None:
            lo = t_first + start_ns if relative_window else start_ns
        if end_ns is not None:
            hi = t_first + end_ns if relative_window else end_ns
        for conn, t_bag, raw in reader.messages(connections=conns):
            kind = wanted[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            t = _stamp_ns(msg, t_bag)
            if (lo is not None and t < lo) or (hi is not None and t > hi):
                continue
            if kind in ("strings", "joints"):
                if kind == "strings" and custom is not None and conn.msgtype == custom.msgtype:
                    pos = np.asarray(getattr(msg, custom.values_field), dtype=float).ravel()
                    names = list(getattr(msg, custom.names_field)) if custom.names_field else \
                        list(string_order or [])[: len(pos)]
                else:
                    names = list(msg.name)
                    pos = np.asarray(msg.position, dtype=float)
                if len(pos) != len(names):
                    raise BagError(f"{path}: a {conn.topic} message has {len(names)} names but "
                                   f"{len(pos)} positions")
                readings = {}
                for n, v in zip(names, pos.tolist()):
                    if n in sensor_names:
                        readings[n] = v
                    else:
                        rec.unknown_names[n] = rec.unknown_names.get(n, 0) + 1
                rec.measurements.append(Measurement(t, kind, readings))
            elif kind == "tip":
                rec.truth_tip[t] = _pose_matrix(msg.pose)
            else:
                rec.truth_backbone[t] = np.stack([_pose_matrix(p) for p in msg.poses]) if msg.poses else \
                    np.zeros((0, 4, 4))
    rec.measurements, rec.faults = audit_stamps(rec.measurements)
    rec.measurements.sort(key=lambda m: m.t_ns)
    return rec


# ----------------------------------------------------------------------------- writing


def _typestore(storage: str) -> Any:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS1_NOETIC if storage == "ros1" else Stores.ROS2_HUMBLE)


class BagWriter:
    """Atomic bag writer (context manager) for ROS 2 mcap / sqlite3 folders and ROS 1 files.

    Messages are built with :meth:`header`, :meth:`joint_state`, :meth:`pose_stamped`, ...
    from this writer's type store (ROS 1 headers carry ``seq``).  On a clean exit the
    temporary output is renamed to ``path``; on an exception it is deleted.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", force: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown storage {storage!r} (expected one of {', '.join(STORAGES)})")
        self.path = Path(path)
        self.storage = storage
        self.force = force
        if self.path.exists() and not force:
            raise BagError(f"{self.path}: exists already (use --force to replace it)")
        if not self.path.parent.exists():
            raise BagError(f"{self.path.parent}: no such directory")
        self.ts = _typestore(storage)
        self.T = self.ts.types
        self._tmp = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._seq = 0

    def __enter__(self) -> BagWriter:
        if self.storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1
            self._writer = Writer1(self._tmp)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer
            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self._tmp, version=ROS2_BAG_VERSION, storage_plugin=plugin)
        self._writer.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self._writer.close()
        except Exception:
            if exc_type is None:
                self._discard()
                raise
        if exc_type is not None:
            self._discard()
            return
        if self.path.exists():
            if not self.force:
                self._discard()
                raise BagError(f"{self.path}: appeared while writing; not replaced")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        if self.storage != "ros1":
            self._fix_metadata_name()
        os.replace(self._tmp, self.path)

    def _fix_metadata_name(self) -> None:
        """ROS 2 storage files carry the folder's name: rename them to the final name."""
        meta = self._tmp / "metadata.yaml"
        if not meta.exists():
            return
        text = meta.read_text()
        for f in self._tmp.iterdir():
            if f.name.startswith(self._tmp.name):
                new = self.path.name + f.name[len(self._tmp.name):]
                f.rename(self._tmp / new)
                text = text.replace(f.name, new)
        meta.write_text(text)

    def _discard(self) -> None:
        if self._tmp.is_dir():
            shutil.rmtree(self._tmp, ignore_errors=True)
        elif self._tmp.exists():
            self._tmp.unlink()

    # ------------------------------------------------------------ messages
    def declare(self, topic: str, msgtype: str) -> None:
        """Add ``topic`` (of ``msgtype``) now, so that it is in the bag even without messages."""
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts)

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Serialise and write ``msg`` on ``topic`` with receive time ``t_ns``."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msg.__msgtype__, typestore=self.ts)
            self._conns[topic] = conn
        data = self.ts.serialize_ros1(msg, msg.__msgtype__) if self.storage == "ros1" else \
            self.ts.serialize_cdr(msg, msg.__msgtype__)
        self._writer.write(conn, int(t_ns), data)

    def header(self, t_ns: int, frame_id: str) -> Any:
        """A ``std_msgs/msg/Header`` stamped ``t_ns``."""
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.storage == "ros1":
            self._seq += 1
            return self.T["std_msgs/msg/Header"](seq=self._seq, stamp=stamp, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def joint_state(self, t_ns: int, names: list[str], positions: Array, frame_id: str = "") -> Any:
        """A ``sensor_msgs/msg/JointState`` with positions only."""
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(t_ns, frame_id), name=list(names), position=np.asarray(positions, dtype=float),
            velocity=np.zeros(0), effort=np.zeros(0))

    def pose(self, T: Array) -> Any:
        """A ``geometry_msgs/msg/Pose`` from a 4x4 transform."""
        q = quaternion_xyzw(T[:3, :3])
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                               w=float(q[3])))

    def pose_stamped(self, t_ns: int, frame_id: str, T: Array) -> Any:
        """A ``geometry_msgs/msg/PoseStamped``."""
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns, frame_id), pose=self.pose(T))

    def pose_array(self, t_ns: int, frame_id: str, frames: Array) -> Any:
        """A ``geometry_msgs/msg/PoseArray`` of frames (N, 4, 4)."""
        return self.T["geometry_msgs/msg/PoseArray"](header=self.header(t_ns, frame_id),
                                                     poses=[self.pose(F) for F in frames])

    def pose_with_covariance(self, t_ns: int, frame_id: str, T: Array, cov: Array) -> Any:
        """A ``geometry_msgs/msg/PoseWithCovarianceStamped`` (covariance 6x6 row-major)."""
        return self.T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.header(t_ns, frame_id),
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(T),
                                                                covariance=np.asarray(cov, dtype=float).reshape(36)))

    def float_array(self, labels_sizes: list[tuple[str, int]], data: Array) -> Any:
        """A ``std_msgs/msg/Float64MultiArray`` with one dimension per ``(label, size)``."""
        dims = [self.T["std_msgs/msg/MultiArrayDimension"](label=lab, size=int(n), stride=int(n))
                for lab, n in labels_sizes]
        return self.T["std_msgs/msg/Float64MultiArray"](
            layout=self.T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
            data=np.asarray(data, dtype=float))


def write_estimates(path: str | Path, estimates: Iterable[Estimate], base_frame: str,
                    storage: str = "mcap", force: bool = False) -> int:
    """Write estimates as in ``datasets/README.md`` section 4; returns the number written."""
    n = 0
    with BagWriter(path, storage, force) as w:
        for topic, types in ESTIMATE_TYPES.items():  # every topic, so that an empty run reads back
            if topic in (EST_TIP, EST_BACKBONE, EST_STATE):
                w.declare(topic, next(iter(types)))
        for est in estimates:
            w.write(EST_TIP, w.pose_with_covariance(est.t_ns, base_frame, est.tip, est.tip_cov), est.t_ns)
            w.write(EST_BACKBONE, w.pose_array(est.t_ns, base_frame, est.backbone), est.t_ns)
            k = len(est.mean)
            w.write(EST_STATE, w.float_array([("state", k), ("covariance", k * k)],
                                             np.concatenate([est.mean, np.asarray(est.cov).ravel()])), est.t_ns)
            n += 1
    return n


@dataclass
class EstimateBag(EstimateTrack):
    """An estimate bag read back: the estimates and any truth topics it carries."""

    truth_tip: dict[int, Array] = field(default_factory=dict)
    truth_backbone: dict[int, Array] = field(default_factory=dict)


def read_estimates(path: str | Path) -> EstimateBag:
    """Read an estimate bag (``datasets/README.md`` section 4 topics) and any truth topics it carries."""
    path = Path(path)
    tips: dict[int, tuple[Array, Array]] = {}
    bbs: dict[int, Array] = {}
    states: dict[int, tuple[Array, Array]] = {}
    truth_tip: dict[int, Array] = {}
    truth_bb: dict[int, Array] = {}
    with _reading(path) as reader:
        topics = {c.topic for c in reader.connections}
        check_topic_types(path, reader.connections, ESTIMATE_TYPES)
        if EST_TIP not in topics:
            raise BagError(f"{path}: no {EST_TIP} topic (is it an estimate bag?)")
        for conn, t_bag, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == EST_TIP:
                tips[_stamp_ns(msg, t_bag)] = (_pose_matrix(msg.pose.pose),
                                               np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6))
            elif conn.topic == EST_BACKBONE:
                bbs[_stamp_ns(msg, t_bag)] = np.stack([_pose_matrix(p) for p in msg.poses]) if msg.poses else \
                    np.zeros((0, 4, 4))
            elif conn.topic == EST_STATE:
                d = np.asarray(msg.data, dtype=float)
                k = int(msg.layout.dim[0].size)
                states[int(t_bag)] = (d[:k], d[k:].reshape(k, k))
            elif conn.topic == TRUTH_TIP:
                truth_tip[_stamp_ns(msg, t_bag)] = _pose_matrix(msg.pose)
            elif conn.topic == TRUTH_BACKBONE:
                truth_bb[_stamp_ns(msg, t_bag)] = np.stack([_pose_matrix(p) for p in msg.poses])
    ts = np.array(sorted(tips), dtype=np.int64)
    st = [states[t] for t in sorted(states)]
    return EstimateBag(ts, np.stack([tips[t][0] for t in ts]) if len(ts) else np.zeros((0, 4, 4)),
                         np.stack([tips[t][1] for t in ts]) if len(ts) else np.zeros((0, 6, 6)),
                         [bbs[t] for t in ts if t in bbs], [s[0] for s in st], [s[1] for s in st],
                         truth_tip, truth_bb)


def read_for_robot(path: str | Path, robot: Robot, start_s: float | None = None,
                   end_s: float | None = None, custom: CustomStrings | None = None) -> Recording:
    """:func:`read_recording` with the robot's topics and names; window in seconds from the bag start."""
    return read_recording(path, robot.sensor_names, robot.topics["strings"], robot.topics["joints"],
                          None if start_s is None else int(round(start_s * 1e9)),
                          None if end_s is None else int(round(end_s * 1e9)), custom=custom,
                          string_order=robot.string_names)


class SimulatedRecording(Protocol):
    """What :func:`write_simulation` needs of a simulation
    (:class:`iscr_fusion.simulation.simulate.Simulation` has it)."""

    robot: Robot
    strings: list[tuple[int, dict[str, float]]]
    joints: list[tuple[int, dict[str, float]]]
    string_times: IntArray
    truth_tip: Array
    truth_backbone: Array
    truth_state: Array | None


SIMULATED_LATENCY_NS = 1_000_000
"""Receive time = stamp + 1 ms in simulated bags."""


def write_simulation(sim: SimulatedRecording, path: str | Path, storage: str = "mcap", force: bool = False) -> None:
    """Write a simulated recording as a bag (``datasets/README.md`` section 3), atomically: the
    sensor topics in stamp order (strings before joints at equal stamps) and, with every strings
    message, the truth tip, backbone and (modal truth) state."""
    robot = sim.robot
    frame = robot.base_frame
    events: list[tuple[int, int, dict[str, float]]] = [(t, 0, d) for t, d in sim.strings]
    events += [(t, 1, d) for t, d in sim.joints]
    events.sort(key=lambda e: (e[0], e[1]))
    truth_at = {int(t): k for k, t in enumerate(sim.string_times)}
    with BagWriter(path, storage, force) as w:
        for t, kind, d in events:
            t_rx = t + SIMULATED_LATENCY_NS
            topic = robot.topics["strings"] if kind == 0 else robot.topics["joints"]
            w.write(topic, w.joint_state(t, list(d), np.array(list(d.values())), frame), t_rx)
            if kind == 0:
                k = truth_at[t]
                w.write(TRUTH_TIP, w.pose_stamped(t, frame, sim.truth_tip[k]), t_rx)
                w.write(TRUTH_BACKBONE, w.pose_array(t, frame, sim.truth_backbone[k]), t_rx)
                if sim.truth_state is not None:
                    w.write(TRUTH_STATE, w.float_array([("state", robot.state_size)], sim.truth_state[k]), t_rx)
