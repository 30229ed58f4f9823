"""Bags in and out (``datasets/README.md`` sections 3 and 4), with rosbags.

Reading: ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap) through ``AnyReader``.
Messages of the strings and joints topics become :class:`Measurement` s (integer-ns stamps
from ``header.stamp``, the receive time where the stamp is zero), merged in time order.  Only
the topics a caller asks for are read, and their messages are decoded from their bytes in
numpy (:mod:`iscr_fusion.io.wire`: a pose array is one ``frombuffer``); :func:`read_recording`
holds a recording, :class:`MeasurementStream` streams one in constant memory.

Writing: every bag is written to a temporary path beside the target and moved into place
only when complete; an existing output is refused unless ``force``; a failed run leaves no
partial file.  The input is only ever opened for reading.
"""

from __future__ import annotations

import heapq
import itertools
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from contextlib import ExitStack, contextmanager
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
from ..kinematics.lie import quaternion_xyzw
from ..kinematics.robot import Robot
from . import wire
from .checks import (
    ESTIMATE_TYPES,
    JOINT_STATE,
    TRUTH_TYPES,
    StampPolicy,
    audit_stamps,
    check_bag_path,
    check_topic_types,
    damaged_bag_errors,
)

ROS2_BAG_VERSION: Literal[9] = 9
"""rosbag2 metadata version written."""


class SensorCounts(Protocol):
    """What a summary needs of an input: where it is, how many sensor messages (and strings
    messages) it had, the reading names the description did not know and the data faults
    counted (``faults``: the stamp policy, dropped readings, live packet counts)
    (:class:`Recording`, :class:`MeasurementStream` and a live session's counts have it)."""

    path: Path
    unknown_names: dict[str, int]
    faults: dict[str, int]

    @property
    def n_messages(self) -> int: ...

    @property
    def n_strings(self) -> int: ...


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

    @property
    def n_messages(self) -> int:
        """Number of sensor messages."""
        return len(self.measurements)

    @property
    def n_strings(self) -> int:
        """Number of strings messages."""
        return sum(1 for m in self.measurements if m.kind == "strings")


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


SENSOR_KINDS = ("strings", "joints")
REORDER_WINDOW = 4096
"""A streamed bag is put in stamp order within this many messages (a message later than that
behind its successors is passed on out of order; the tracker refuses it, and counts it)."""


@dataclass
class _Source:
    """What turns the raw messages of one open bag into :class:`Measurement` s and truth arrays:
    the one place where a bag message is decoded (:meth:`decode`)."""

    path: Path
    reader: Any
    sensor_names: set[str]
    custom: CustomStrings | None
    string_order: list[str]
    unknown_names: dict[str, int]

    @property
    def ros1(self) -> bool:
        return not bool(self.reader.is2)

    def decode(self, kind: str, conn: Any, t_bag: int, raw: bytes) -> tuple[int, Any]:
        """``(stamp [ns], payload)``: a :class:`Measurement` for the sensor kinds, a 4x4 pose for
        ``tip``, an (N, 4, 4) array for ``backbone``.  The stamp is ``header.stamp``, the receive
        time where it is zero."""
        m: Measurement | Array
        try:
            if kind in SENSOR_KINDS:
                t, m = self._sensor(kind, conn, raw)
            elif kind == "tip":
                t, m = wire.decode_pose_stamped(raw, self.ros1)
            else:
                t, m = wire.decode_pose_array(raw, self.ros1)
        except wire.WireError as exc:
            raise BagError(f"{self.path}: a {conn.topic} message cannot be read ({exc})") from None
        if t == 0:
            t = int(t_bag)
            if isinstance(m, Measurement):
                m.t_ns = t
        return t, m

    def _sensor(self, kind: str, conn: Any, raw: bytes) -> tuple[int, Measurement]:
        custom = self.custom
        if kind == "strings" and custom is not None and conn.msgtype == custom.msgtype:
            msg = self.reader.deserialize(raw, conn.msgtype)
            st = getattr(msg, "header", None)  # a custom strings message without a header: the receive time
            t = 0 if st is None else int(st.stamp.sec) * 1_000_000_000 + int(st.stamp.nanosec)
            pos = np.asarray(getattr(msg, custom.values_field), dtype=float).ravel()
            names = list(getattr(msg, custom.names_field)) if custom.names_field else self.string_order[: len(pos)]
        elif conn.msgtype == wire.JOINT_STATE:
            d = wire.decode_joint_state(raw, self.ros1)
            t, names, pos = d.stamp_ns, d.names, d.position
        else:
            raise BagError(f"{self.path}: {conn.topic} has type {conn.msgtype}, expected {wire.JOINT_STATE}")
        if len(pos) != len(names):
            raise BagError(f"{self.path}: a {conn.topic} message has {len(names)} names but {len(pos)} positions")
        readings = {}
        known = self.sensor_names
        for n, v in zip(names, pos.tolist()):
            if n in known:
                readings[n] = v
            else:
                self.unknown_names[n] = self.unknown_names.get(n, 0) + 1
        return t, Measurement(t, kind, readings)


def _open_source(reader: Any, path: Path, wanted: dict[str, str], sensor_names: set[str],
                 custom: CustomStrings | None, string_order: list[str] | None, require_sensors: bool,
                 start_ns: int | None, end_ns: int | None, relative_window: bool,
                 unknown: dict[str, int]) -> tuple[_Source, list[Any], dict[str, str], int | None, int | None]:
    """Check the topics and build the decoder; returns it, the connections to read (only the
    ``wanted`` topics: nothing else is ever decoded), every topic's type and the absolute window."""
    topics = {c.topic: c.msgtype for c in reader.connections}
    conns = [c for c in reader.connections if c.topic in wanted]
    strings_topic, joints_topic = ([t for t, k in wanted.items() if k == kind] or [""] for kind in SENSOR_KINDS)
    sensor = {JOINT_STATE} | ({custom.msgtype} if custom else set())
    check_topic_types(path, conns, {strings_topic[0]: sensor, joints_topic[0]: {JOINT_STATE}} | TRUTH_TYPES)
    if require_sensors and not any(wanted[c.topic] in SENSOR_KINDS for c in conns):
        sensors = [t for t, k in wanted.items() if k in SENSOR_KINDS]
        raise BagError(f"{path}: has neither {' nor '.join(sensors)} "
                       f"(topics: {', '.join(sorted(topics)) or 'none'})")
    t_first = reader.start_time
    lo = hi = None
    if start_ns is not None:
        lo = t_first + start_ns if relative_window else start_ns
    if end_ns is not None:
        hi = t_first + end_ns if relative_window else end_ns
    src = _Source(path, reader, sensor_names, custom, list(string_order or []), unknown)
    return src, conns, topics, lo, hi


def _decoded(src: _Source, conns: list[Any], wanted: dict[str, str], lo: int | None,
             hi: int | None) -> Iterator[tuple[str, int, Any]]:
    """``(kind, stamp, payload)`` of every message of ``conns`` inside the window, in bag order."""
    for conn, t_bag, raw in src.reader.messages(connections=conns):
        kind = wanted[conn.topic]
        t, payload = src.decode(kind, conn, t_bag, raw)
        if (lo is not None and t < lo) or (hi is not None and t > hi):
            continue
        yield kind, t, payload


def _wanted(strings_topic: str, joints_topic: str, truth: bool) -> dict[str, str]:
    wanted = {strings_topic: "strings", joints_topic: "joints"}
    if truth:
        wanted |= {TRUTH_TIP: "tip", TRUTH_BACKBONE: "backbone"}
    return wanted


def read_recording(path: str | Path, sensor_names: set[str], strings_topic: str = DEFAULT_TOPICS["strings"],
                   joints_topic: str = DEFAULT_TOPICS["joints"], start_ns: int | None = None,
                   end_ns: int | None = None, relative_window: bool = True,
                   custom: CustomStrings | None = None, string_order: list[str] | None = None,
                   require_sensors: bool = True, truth: bool = True, sensors: bool = True) -> Recording:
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
    truth, sensors : read the truth topics / the sensor topics (topics not read are never
        deserialised: ``track`` and ``smooth`` read no truth unless they draw it).

    Raises
    ------
    BagError
        for a missing or damaged bag, or one with neither sensor topic.
    """
    path = Path(path)
    rec = Recording(path)
    wanted = _wanted(strings_topic, joints_topic, truth)
    if not sensors:
        wanted = {t: k for t, k in wanted.items() if k not in SENSOR_KINDS}
    with _reading(path, custom) as reader:
        src, conns, rec.topics, lo, hi = _open_source(reader, path, wanted, sensor_names, custom, string_order,
                                                     require_sensors and sensors, start_ns, end_ns,
                                                     relative_window, rec.unknown_names)
        for kind, t, payload in _decoded(src, conns, wanted, lo, hi):
            if kind == "tip":
                rec.truth_tip[t] = payload
            elif kind == "backbone":
                rec.truth_backbone[t] = payload
            else:
                rec.measurements.append(payload)
    rec.measurements, rec.faults = audit_stamps(rec.measurements)
    rec.measurements.sort(key=lambda m: m.t_ns)
    return rec


class MeasurementStream:
    """The sensor messages of a bag as :class:`Measurement` s in stamp order, read in one pass.

    Use as a context manager (opening checks the bag and its topics' message types), then
    iterate once.  Memory does not grow with the recording: messages are put in stamp order
    within :data:`REORDER_WINDOW` messages (a heap, stable for equal stamps), and only counts are
    kept (``n_messages``, ``n_strings``, ``unknown_names``, and ``faults``: the stamp policy of
    :func:`~iscr_fusion.io.checks.audit_stamps` applied as the messages pass,
    :class:`~iscr_fusion.io.checks.StampPolicy`).  Truth topics are not read.
    """

    def __init__(self, path: str | Path, sensor_names: set[str], strings_topic: str = DEFAULT_TOPICS["strings"],
                 joints_topic: str = DEFAULT_TOPICS["joints"], start_ns: int | None = None,
                 end_ns: int | None = None, custom: CustomStrings | None = None,
                 string_order: list[str] | None = None, reorder: int = REORDER_WINDOW) -> None:
        self.path = Path(path)
        self.unknown_names: dict[str, int] = {}
        self.n_messages = 0
        self.n_strings = 0
        self.total = 0
        """Messages on the sensor topics (before the time window): a progress bar's total."""
        self.topics: dict[str, str] = {}
        self.stamps = StampPolicy()
        self.faults = self.stamps.counts
        """Stamp-policy counts (and, from the command, the reading faults): the summary's data faults."""
        self._args = (sensor_names, strings_topic, joints_topic, start_ns, end_ns, custom, string_order)
        self._reorder = max(1, int(reorder))
        self._stack: ExitStack | None = None
        self._items: Iterator[tuple[str, int, Any]] | None = None

    def __enter__(self) -> MeasurementStream:
        names, strings_topic, joints_topic, start_ns, end_ns, custom, order = self._args
        self._stack = ExitStack()
        try:
            reader = self._stack.enter_context(_reading(self.path, custom))
            wanted = _wanted(strings_topic, joints_topic, truth=False)
            src, conns, self.topics, lo, hi = _open_source(reader, self.path, wanted, names, custom, order, True,
                                                           start_ns, end_ns, True, self.unknown_names)
            self.total = sum(int(getattr(c, "msgcount", 0) or 0) for c in conns)
            self._items = _guarded(self.path, _decoded(src, conns, wanted, lo, hi))
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._stack is not None:
            self._stack.close()

    def __iter__(self) -> Iterator[Measurement]:
        if self._items is None:
            raise RuntimeError("open the stream with `with` before iterating it")
        heap: list[tuple[int, int, bool, Measurement]] = []
        policy = self.stamps
        for seq, (_, t, m) in enumerate(self._items):
            backwards = policy.arrive(m)
            if backwards is None:
                continue
            heapq.heappush(heap, (t, seq, backwards, m))
            if len(heap) > self._reorder:
                item = heapq.heappop(heap)
                if policy.emit(item[3], item[2]):
                    yield self._count(item[3])
        while heap:
            item = heapq.heappop(heap)
            if policy.emit(item[3], item[2]):
                yield self._count(item[3])

    def _count(self, m: Measurement) -> Measurement:
        self.n_messages += 1
        self.n_strings += m.kind == "strings"
        return m


def _guarded(path: Path, items: Iterator[tuple[str, int, Any]]) -> Iterator[tuple[str, int, Any]]:
    """``items`` with the reader's errors (a bag damaged past its start) turned into one :class:`BagError`."""
    try:
        yield from items
    except BagError:
        raise
    except _reader_errors() as exc:
        text = str(exc).strip().splitlines()
        raise BagError(f"{path}: cannot read bag ({type(exc).__name__}: {text[0] if text else 'damaged'})") from None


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
    @property
    def ros1(self) -> bool:
        """Whether messages are serialised for ROS 1 (else CDR)."""
        return self.storage == "ros1"

    def next_seq(self) -> int:
        """The ``seq`` of the next ROS 1 header (0 for ROS 2, whose headers have none)."""
        if not self.ros1:
            return 0
        self._seq += 1
        return self._seq

    def write_raw(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None:
        """Write an already serialised message (:mod:`iscr_fusion.io.wire`) on ``topic``."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.ts)
            self._conns[topic] = conn
        self._writer.write(conn, int(t_ns), data)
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

    def latch(self, topic: str, msgtype: str) -> None:
        """Open ``topic`` as latched, before its first message: transient-local durability in ROS 2
        (``ros2 bag play`` then serves it to late subscribers), ``latching=1`` in ROS 1."""
        if self.storage == "ros1":
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts, latching=1)
            return
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
        zero = QosTime(0, 0)
        qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                  QosLiveliness.AUTOMATIC, zero, False)
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts,
                                                         offered_qos_profiles=[qos])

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
        """A ``geometry_msgs/msg/PoseArray`` of frames (N, 4, 4) (the bag writers below write
        pose arrays as bytes, :func:`iscr_fusion.io.wire.encode_pose_array`, without message objects)."""
        P, Pt, Qt = self.T["geometry_msgs/msg/Pose"], self.T["geometry_msgs/msg/Point"], \
            self.T["geometry_msgs/msg/Quaternion"]
        rows = wire.matrices_to_poses(np.asarray(frames, dtype=float).reshape(-1, 4, 4)).tolist()
        return self.T["geometry_msgs/msg/PoseArray"](
            header=self.header(t_ns, frame_id),
            poses=[P(position=Pt(x=r[0], y=r[1], z=r[2]), orientation=Qt(x=r[3], y=r[4], z=r[5], w=r[6]))
                   for r in rows])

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


WRITE_CHUNK = 256
"""Estimates (or simulated samples) converted to pose rows in one vectorised call."""


def _chunks(items: Iterable[Any], n: int) -> Iterator[list[Any]]:
    it = iter(items)
    while chunk := list(itertools.islice(it, n)):
        yield chunk


def write_estimates(path: str | Path, estimates: Iterable[Estimate], base_frame: str,
                    storage: str = "mcap", force: bool = False, robot: Robot | None = None) -> int:
    """Write estimates as in ``datasets/README.md`` section 4; returns the number written.

    With ``robot``, also ``/robot_description`` and ``/tf`` (section 8, :mod:`iscr_fusion.io.tf`).

    ``estimates`` may be a generator: it is consumed in chunks of :data:`WRITE_CHUNK` (the tip
    and backbone poses of a chunk become pose rows in one vectorised call) and nothing else is
    kept, so a stream of any length is written in constant memory.
    """
    from .tf import TfWriter
    tf = TfWriter(robot) if robot is not None else None
    n = 0
    with BagWriter(path, storage, force) as w:
        ros1 = w.ros1
        for topic, types in ESTIMATE_TYPES.items():  # every topic, so that an empty run reads back
            if topic in (EST_TIP, EST_BACKBONE, EST_STATE):
                w.declare(topic, next(iter(types)))
        for chunk in _chunks(estimates, WRITE_CHUNK):
            counts = [len(e.backbone) for e in chunk]
            frames = np.concatenate([np.stack([e.tip for e in chunk])] + [e.backbone for e in chunk if len(e.backbone)])
            rows = wire.matrices_to_poses(frames)
            tips, bbs = rows[: len(chunk)], np.split(rows[len(chunk):], np.cumsum(counts)[:-1])
            for est, tip, bb in zip(chunk, tips, bbs):
                t = int(est.t_ns)
                if tf is not None:
                    tf.write(w, est)
                w.write_raw(EST_TIP, wire.POSE_WITH_COVARIANCE,
                            wire.encode_pose_with_covariance(t, base_frame, tip, est.tip_cov, ros1, w.next_seq()), t)
                w.write_raw(EST_BACKBONE, wire.POSE_ARRAY,
                            wire.encode_pose_array(t, base_frame, bb, ros1, w.next_seq()), t)
                k = len(est.mean)
                w.write_raw(EST_STATE, wire.FLOAT64_ARRAY, wire.encode_float64_array(
                    [("state", k), ("covariance", k * k)], np.concatenate([est.mean, np.asarray(est.cov).ravel()]),
                    ros1), t)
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
        ros1 = not reader.is2
        read = {EST_TIP, EST_BACKBONE, EST_STATE, TRUTH_TIP, TRUTH_BACKBONE}
        conns = [c for c in reader.connections if c.topic in read]
        try:
            for conn, t_bag, raw in reader.messages(connections=conns):
                topic = conn.topic
                if topic == EST_TIP:
                    t, T, C = wire.decode_pose_with_covariance(raw, ros1)
                    tips[t or int(t_bag)] = (T, C)
                elif topic == EST_BACKBONE:
                    t, F = wire.decode_pose_array(raw, ros1)
                    bbs[t or int(t_bag)] = F
                elif topic == EST_STATE:
                    dims, d = wire.decode_float64_array(raw, ros1)
                    k = int(dims[0][1]) if dims else 0
                    states[int(t_bag)] = (d[:k], d[k:].reshape(k, k))
                elif topic == TRUTH_TIP:
                    t, T = wire.decode_pose_stamped(raw, ros1)
                    truth_tip[t or int(t_bag)] = T
                else:
                    t, F = wire.decode_pose_array(raw, ros1)
                    truth_bb[t or int(t_bag)] = F
        except wire.WireError as exc:
            raise BagError(f"{path}: a message cannot be read ({exc})") from None
    ts = np.array(sorted(tips), dtype=np.int64)
    st = [states[t] for t in sorted(states)]
    return EstimateBag(ts, np.stack([tips[t][0] for t in ts]) if len(ts) else np.zeros((0, 4, 4)),
                         np.stack([tips[t][1] for t in ts]) if len(ts) else np.zeros((0, 6, 6)),
                         [bbs[t] for t in ts if t in bbs], [s[0] for s in st], [s[1] for s in st],
                         truth_tip, truth_bb)


def _ns(seconds: float | None) -> int | None:
    return None if seconds is None else int(round(seconds * 1e9))


def read_for_robot(path: str | Path, robot: Robot, start_s: float | None = None,
                   end_s: float | None = None, custom: CustomStrings | None = None, truth: bool = True) -> Recording:
    """:func:`read_recording` with the robot's topics and names; window in seconds from the bag start
    (``truth=False``: the truth topics are not read)."""
    return read_recording(path, robot.sensor_names, robot.topics["strings"], robot.topics["joints"],
                          _ns(start_s), _ns(end_s), custom=custom, string_order=robot.string_names, truth=truth)


def stream_for_robot(path: str | Path, robot: Robot, start_s: float | None = None, end_s: float | None = None,
                     custom: CustomStrings | None = None) -> MeasurementStream:
    """A :class:`MeasurementStream` with the robot's topics and names (open it with ``with``)."""
    return MeasurementStream(path, robot.sensor_names, robot.topics["strings"], robot.topics["joints"],
                             _ns(start_s), _ns(end_s), custom, robot.string_names)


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
    message, the truth tip, backbone and (modal truth) state (poses converted a chunk at a time)."""
    robot = sim.robot
    frame = robot.base_frame
    events: list[tuple[int, int, dict[str, float]]] = [(t, 0, d) for t, d in sim.strings]
    events += [(t, 1, d) for t, d in sim.joints]
    events.sort(key=lambda e: (e[0], e[1]))
    truth_at = {int(t): k for k, t in enumerate(sim.string_times)}
    topics = (robot.topics["strings"], robot.topics["joints"])
    with BagWriter(path, storage, force) as w:
        ros1 = w.ros1
        for chunk in _chunks(events, WRITE_CHUNK):
            ks = [truth_at[t] for t, kind, _ in chunk if kind == 0]
            tip_rows = wire.matrices_to_poses(sim.truth_tip[ks]) if ks else np.zeros((0, 7))
            bb_rows = wire.matrices_to_poses(sim.truth_backbone[ks]) if ks else np.zeros((0, 0, 7))
            i = 0
            for t, kind, d in chunk:
                t_rx = t + SIMULATED_LATENCY_NS
                w.write_raw(topics[kind], wire.JOINT_STATE,
                            wire.encode_joint_state(t, frame, list(d), np.fromiter(d.values(), float, len(d)), ros1,
                                                    w.next_seq()), t_rx)
                if kind == 0:
                    w.write_raw(TRUTH_TIP, wire.POSE_STAMPED,
                                wire.encode_pose_stamped(t, frame, tip_rows[i], ros1, w.next_seq()), t_rx)
                    w.write_raw(TRUTH_BACKBONE, wire.POSE_ARRAY,
                                wire.encode_pose_array(t, frame, bb_rows[i], ros1, w.next_seq()), t_rx)
                    if sim.truth_state is not None:
                        w.write_raw(TRUTH_STATE, wire.FLOAT64_ARRAY, wire.encode_float64_array(
                            [("state", robot.state_size)], sim.truth_state[ks[i]], ros1), t_rx)
                    i += 1
