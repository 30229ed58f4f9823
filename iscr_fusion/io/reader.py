"""Reading bags (``datasets/README.md`` sections 3 and 4), with rosbags: a recording held whole,
and estimate bags.

ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap) are opened through ``AnyReader``.
What to read is one :class:`BagQuery` (topics, the description's reading names, a time window,
the truth topics or not, a custom strings message).  Messages of the strings and joints topics
become :class:`~iscr_fusion.estimation.types.Measurement` s (integer-ns stamps from
``header.stamp``, the receive time where the stamp is zero); only the topics asked for are read,
and their messages are decoded from their bytes in numpy (:mod:`iscr_fusion.io.wire`: a pose
array is one ``frombuffer``).  :func:`read_recording` holds a recording (merged in stamp
order, :func:`~iscr_fusion.io.checks.audit_stamps` applied); :class:`~iscr_fusion.io.stream.MeasurementStream`
streams one through the same :func:`open_recording`.

Errors: a missing or damaged bag is one :class:`~iscr_fusion.errors.BagError` line.  Only what
the readers raise is wrapped, and only where they raise it (:func:`raised_by_reader`): around
opening the bag, each step of rosbags' message iterator and rosbags' deserialisation of a custom
strings message, and the numpy decoder's :class:`~iscr_fusion.io.wire.WireError`.  Anything else
raised while a bag is read (a ``KeyError`` or ``IndexError`` in this package's code) is a
programming error and propagates as it is.  The input is only ever opened for reading.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Set
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .._typing import Array
from ..conventions import (
    DEFAULT_TOPICS,
    EST_BACKBONE,
    EST_STATE,
    EST_TIP,
    SMOOTHED_TOPICS,
    TRUTH_BACKBONE,
    TRUTH_TIP,
)
from ..errors import BagError
from ..estimation.types import EstimateTrack, Measurement, strings_of
from ..kinematics.robot import Robot
from . import wire
from .checks import ESTIMATE_TYPES, JOINT_STATE, TRUTH_TYPES, audit_stamps, check_bag_path, check_topic_types

SENSOR_KINDS = ("strings", "joints")
"""The kinds of the sensor topics (:attr:`BagQuery.strings_topic`, :attr:`BagQuery.joints_topic`)."""


class SensorCounts(Protocol):
    """What a summary needs of an input: where it is, how many sensor messages (and strings
    messages) it had, the reading names the description did not know and the data faults
    counted (``faults``: the stamp policy, dropped readings, live packet counts)
    (:class:`Recording`, :class:`~iscr_fusion.io.stream.MeasurementStream` and a live session's
    counts have it)."""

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
    topics : every topic of the bag -> its message type.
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
        except Exception as exc:  # rosbags' message parser raises its own (and parsimonious's) errors
            raise BagError(f"{path}: invalid message definition for {msgtype} ({exc})") from None
        names = {f[0] for f in fields[msgtype][1]}
        for f in (values_field, names_field):
            if f is not None and f not in names:
                raise BagError(f"{path}: {msgtype} has no field {f!r} (fields: {', '.join(sorted(names))})")
        return cls(msgtype, text, values_field, names_field)


def _ns(seconds: float | None) -> int | None:
    return None if seconds is None else int(round(seconds * 1e9))


@dataclass(frozen=True)
class BagQuery:
    """What to read of a recording bag.

    Attributes
    ----------
    sensor_names : the reading names the description knows (strings, tendons, joints); readings
        of other names are counted in ``unknown_names``.
    strings_topic, joints_topic : the sensor topics.
    start_ns, end_ns : time window [ns]; relative to the bag's first message when
        ``relative_window`` (as ``--start/--end`` seconds on the command line), else absolute.
    custom : a user-defined strings message (its type on the strings topic); ``string_order``
        the string names in description order, for messages without a names field.
    sensors, truth : read the sensor topics / the truth topics (topics not read are never
        deserialised: ``track`` and ``smooth`` read no truth unless they draw it).
    require_sensors : refuse a bag with neither sensor topic (when ``sensors``).
    """

    sensor_names: Set[str] = frozenset()
    strings_topic: str = DEFAULT_TOPICS["strings"]
    joints_topic: str = DEFAULT_TOPICS["joints"]
    start_ns: int | None = None
    end_ns: int | None = None
    relative_window: bool = True
    custom: CustomStrings | None = None
    string_order: tuple[str, ...] = ()
    sensors: bool = True
    truth: bool = True
    require_sensors: bool = True

    @classmethod
    def for_robot(cls, robot: Robot, start_s: float | None = None, end_s: float | None = None,
                  custom: CustomStrings | None = None, truth: bool = True) -> BagQuery:
        """The robot's topics and names; window in seconds from the bag start."""
        return cls(frozenset(robot.sensor_names), robot.topics["strings"], robot.topics["joints"], _ns(start_s),
                   _ns(end_s), custom=custom, string_order=tuple(robot.string_names), truth=truth)

    @classmethod
    def truth_only(cls) -> BagQuery:
        """Only the truth topics of a simulated bag (``evaluate --truth``)."""
        return cls(sensors=False, require_sensors=False)

    @property
    def kinds(self) -> dict[str, str]:
        """The topics to read -> their kind (``strings``, ``joints``, ``tip``, ``backbone``)."""
        out = {self.strings_topic: "strings", self.joints_topic: "joints"} if self.sensors else {}
        if self.truth:
            out |= {TRUTH_TIP: "tip", TRUTH_BACKBONE: "backbone"}
        return out


# ----------------------------------------------------------------------------- the readers' errors


def reader_errors() -> tuple[type[Exception], ...]:
    """The errors rosbags' readers declare for a missing, truncated or corrupt bag: ``AnyReaderError``,
    ``rosbag1.ReaderError``, ``rosbag2.ReaderError``, ``FileNotFoundError`` (a path or a storage file
    missing), ``UnicodeDecodeError`` (random bytes read as a header), and this package's
    :class:`~iscr_fusion.io.wire.WireError` (bytes that do not parse as their message type)."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    return (AnyReaderError, Reader1Error, Reader2Error, FileNotFoundError, UnicodeDecodeError, wire.WireError)


def raised_by_reader(exc: BaseException) -> bool:
    """Whether ``exc``, caught around a call into rosbags (opening a bag, the next message), is the
    reader's: one of :func:`reader_errors`, or raised inside rosbags' own code.  On damaged bytes
    rosbags also lets other exceptions out of its parsers (found by fuzzing: an ``AssertionError``
    in the ROS 1 reader, a ``KeyError`` hashing a damaged schema, an ``OverflowError`` on an mcap
    index, sqlite's ``CorruptError``); the same types raised by this package's code are bugs and
    are never caught (only rosbags runs inside those calls: nothing of this package is called
    back from it)."""
    if isinstance(exc, reader_errors()):
        return True
    if not isinstance(exc, Exception):
        return False
    import rosbags  # a namespace package: its folders are __path__
    roots = tuple(os.path.join(os.path.realpath(p), "") for p in rosbags.__path__)
    tb = exc.__traceback__
    while tb is not None:
        if os.path.realpath(tb.tb_frame.f_code.co_filename).startswith(roots):
            return True
        tb = tb.tb_next
    return False


def damaged(path: Path, exc: BaseException) -> BagError:
    """The one line of a bag a reader could not read."""
    text = str(exc).strip().splitlines()
    return BagError(f"{path}: cannot read bag ({type(exc).__name__}: {text[0] if text else 'damaged'})")


NO_DEFINITIONS = "Bag contains no type definitions"
"""How rosbags' ``AnyReaderError`` begins for a bag that embeds no message definitions."""


def _any_reader(path: Path, custom: CustomStrings | None) -> Any:
    """An opened ``AnyReader``: with the message definitions the bag embeds (every bag iscr-fusion
    writes, ROS 1 bags, mcap, rosbag2 from Iron on), else with rosbags' ROS 2 Humble types and
    ``custom``'s (older sqlite3 bags): only then is that store (some 150 types) loaded."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    reader = AnyReader([path])
    try:
        reader.open()
        return reader
    except AnyReaderError as exc:
        if not str(exc).startswith(NO_DEFINITIONS):
            raise
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_HUMBLE)
    if custom is not None:
        store.register(get_types_from_msg(custom.definition, custom.msgtype))
    reader = AnyReader([path], default_typestore=store)
    reader.open()
    return reader


@contextmanager
def open_reader(path: Path, custom: CustomStrings | None = None) -> Iterator[Any]:
    """An open ``AnyReader`` of ``path`` (:func:`_any_reader`); a missing or damaged bag is a
    :class:`BagError` (what the reader raises while opening it, :func:`raised_by_reader`)."""
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    check_bag_path(path)
    try:
        reader = _any_reader(path, custom)
    except Exception as exc:
        if not raised_by_reader(exc):
            raise
        raise damaged(path, exc) from None
    try:
        yield reader
    finally:
        reader.close()


def messages(path: Path, reader: Any, connections: list[Any]) -> Iterator[tuple[Any, int, bytes]]:
    """``reader.messages(connections)``: ``(connection, receive time [ns], bytes)``; what the
    reader raises on a bag damaged past its start (:func:`raised_by_reader`) is a :class:`BagError`,
    and nothing raised by the caller between two messages is touched."""
    it = iter(reader.messages(connections=connections))
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:
            if not raised_by_reader(exc):
                raise
            raise damaged(path, exc) from None
        yield item


# ----------------------------------------------------------------------------- recordings


@dataclass
class Decoder:
    """What turns the raw messages of one open recording into :class:`Measurement` s and truth
    arrays: the one place where a recording's message is decoded (:meth:`decode`)."""

    path: Path
    reader: Any
    query: BagQuery
    unknown_names: dict[str, int]

    @property
    def ros1(self) -> bool:
        """Whether the bag is a ROS 1 bag."""
        return not bool(self.reader.is2)

    def decode(self, kind: str, conn: Any, t_bag: int, raw: bytes) -> tuple[int, Measurement | Array]:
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

    def _custom(self, conn: Any, raw: bytes) -> tuple[int, list[str], Array]:
        custom = self.query.custom
        assert custom is not None
        try:
            msg = self.reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            if not raised_by_reader(exc):
                raise
            raise BagError(f"{self.path}: a {conn.topic} message cannot be read ({type(exc).__name__}: "
                           f"{exc})") from None
        st = getattr(msg, "header", None)  # a custom strings message without a header: the receive time
        t = 0 if st is None else int(st.stamp.sec) * 1_000_000_000 + int(st.stamp.nanosec)
        try:
            pos = np.asarray(getattr(msg, custom.values_field), dtype=float).ravel()
        except (TypeError, ValueError):
            raise BagError(f"{self.path}: field {custom.values_field!r} of {custom.msgtype} does not hold "
                           "numbers") from None
        names = list(getattr(msg, custom.names_field)) if custom.names_field \
            else list(self.query.string_order[: len(pos)])
        return t, names, pos

    def _sensor(self, kind: str, conn: Any, raw: bytes) -> tuple[int, Measurement]:
        custom = self.query.custom
        if kind == "strings" and custom is not None and conn.msgtype == custom.msgtype:
            t, names, pos = self._custom(conn, raw)
        elif conn.msgtype == wire.JOINT_STATE:
            d = wire.decode_joint_state(raw, self.ros1)
            t, names, pos = d.stamp_ns, d.names, d.position
        else:
            raise BagError(f"{self.path}: {conn.topic} has type {conn.msgtype}, expected {wire.JOINT_STATE}")
        if len(pos) != len(names):
            raise BagError(f"{self.path}: a {conn.topic} message has {len(names)} names but {len(pos)} positions")
        readings = {}
        known = self.query.sensor_names
        for n, v in zip(names, pos.tolist()):
            if n in known:
                readings[n] = v
            else:
                self.unknown_names[n] = self.unknown_names.get(n, 0) + 1
        return t, Measurement(t, kind, readings)


@dataclass(frozen=True)
class OpenRecording:
    """An open recording checked against its query (:func:`open_recording`).

    Attributes
    ----------
    decoder : decodes its messages.  connections : the connections of the topics asked for
    (nothing else is ever read).  kinds : topic -> kind of those topics.  topics : every topic of
    the bag -> its message type.  start_ns, end_ns : the absolute time window [ns] (None: open).
    """

    decoder: Decoder
    connections: list[Any]
    kinds: dict[str, str]
    topics: dict[str, str]
    start_ns: int | None
    end_ns: int | None

    @property
    def total(self) -> int:
        """Messages on the topics read (before the time window): a progress bar's total."""
        return sum(int(getattr(c, "msgcount", 0) or 0) for c in self.connections)

    def decoded(self) -> Iterator[tuple[str, int, Measurement | Array]]:
        """``(kind, stamp, payload)`` of every message read inside the window, in bag order."""
        dec, lo, hi = self.decoder, self.start_ns, self.end_ns
        for conn, t_bag, raw in messages(dec.path, dec.reader, self.connections):
            kind = self.kinds[conn.topic]
            t, payload = dec.decode(kind, conn, t_bag, raw)
            if (lo is not None and t < lo) or (hi is not None and t > hi):
                continue
            yield kind, t, payload


def open_recording(reader: Any, path: Path, query: BagQuery, unknown_names: dict[str, int]) -> OpenRecording:
    """Check the topics of an open bag against ``query`` (their message types; a bag with neither
    sensor topic is refused when ``query.require_sensors``) and make its decoder, which counts
    unknown reading names into ``unknown_names``."""
    kinds = query.kinds
    topics = {c.topic: c.msgtype for c in reader.connections}
    conns = [c for c in reader.connections if c.topic in kinds]
    sensor = {JOINT_STATE} | ({query.custom.msgtype} if query.custom else set())
    expected = TRUTH_TYPES | ({query.strings_topic: sensor, query.joints_topic: {JOINT_STATE}} if query.sensors else {})
    check_topic_types(path, conns, expected)
    if query.sensors and query.require_sensors and not any(kinds[c.topic] in SENSOR_KINDS for c in conns):
        sensors = [t for t, k in kinds.items() if k in SENSOR_KINDS]
        raise BagError(f"{path}: has neither {' nor '.join(sensors)} "
                       f"(topics: {', '.join(sorted(topics)) or 'none'})")
    t_first = reader.start_time
    lo = hi = None
    if query.start_ns is not None:
        lo = t_first + query.start_ns if query.relative_window else query.start_ns
    if query.end_ns is not None:
        hi = t_first + query.end_ns if query.relative_window else query.end_ns
    return OpenRecording(Decoder(path, reader, query, unknown_names), conns, kinds, topics, lo, hi)


def read_recording(path: str | Path, query: BagQuery) -> Recording:
    """Read the sensor and truth messages of a bag (:class:`BagQuery` says which), held whole.

    Parameters
    ----------
    path : ROS 1 ``.bag`` file or ROS 2 bag folder.
    query : topics, names, time window, truth or not, custom strings message.

    Raises
    ------
    BagError
        for a missing or damaged bag, or one with neither sensor topic.
    """
    path = Path(path)
    rec = Recording(path)
    with open_reader(path, query.custom) as reader:
        src = open_recording(reader, path, query, rec.unknown_names)
        rec.topics = src.topics
        for kind, t, payload in src.decoded():
            if kind == "tip":
                assert isinstance(payload, np.ndarray)
                rec.truth_tip[t] = payload
            elif kind == "backbone":
                assert isinstance(payload, np.ndarray)
                rec.truth_backbone[t] = payload
            else:
                assert isinstance(payload, Measurement)
                rec.measurements.append(payload)
    rec.measurements, rec.faults = audit_stamps(rec.measurements)
    rec.measurements.sort(key=lambda m: m.t_ns)
    return rec


def read_for_robot(path: str | Path, robot: Robot, start_s: float | None = None,
                   end_s: float | None = None, custom: CustomStrings | None = None, truth: bool = True) -> Recording:
    """:func:`read_recording` of :meth:`BagQuery.for_robot` (window in seconds from the bag start;
    ``truth=False``: the truth topics are not read)."""
    return read_recording(path, BagQuery.for_robot(robot, start_s, end_s, custom, truth))


# ----------------------------------------------------------------------------- estimate bags


@dataclass
class EstimateBag(EstimateTrack):
    """An estimate bag read back: the estimates and any truth topics it carries."""

    truth_tip: dict[int, Array] = field(default_factory=dict)
    truth_backbone: dict[int, Array] = field(default_factory=dict)
    topics: set[str] = field(default_factory=set)
    """Every topic of the bag (e.g. whether it carries a smoothed stream, ``track --lag``)."""


def read_estimates(path: str | Path, smoothed: bool = False) -> EstimateBag:
    """Read an estimate bag (``datasets/README.md`` section 4 topics) and any truth topics it carries;
    ``smoothed``: the fixed-lag smoother's stream (``/iscr/estimate/smoothed/*``, ``--lag S``) instead
    of the EKF's."""
    path = Path(path)
    tip_topic, bb_topic, state_topic = (EST_TIP, EST_BACKBONE, EST_STATE)
    if smoothed:
        tip_topic, bb_topic, state_topic = (SMOOTHED_TOPICS[t] for t in (EST_TIP, EST_BACKBONE, EST_STATE))
    tips: dict[int, tuple[Array, Array]] = {}
    bbs: dict[int, Array] = {}
    states: dict[int, tuple[Array, Array]] = {}
    truth_tip: dict[int, Array] = {}
    truth_bb: dict[int, Array] = {}
    with open_reader(path) as reader:
        topics = {c.topic for c in reader.connections}
        check_topic_types(path, reader.connections, ESTIMATE_TYPES)
        if tip_topic not in topics:
            what = "an estimate bag of track --lag" if smoothed else "an estimate bag"
            raise BagError(f"{path}: no {tip_topic} topic (is it {what}?)")
        ros1 = not reader.is2
        read = {tip_topic, bb_topic, state_topic, TRUTH_TIP, TRUTH_BACKBONE}
        conns = [c for c in reader.connections if c.topic in read]
        try:
            for conn, t_bag, raw in messages(path, reader, conns):
                topic = conn.topic
                if topic == tip_topic:
                    t, T, C = wire.decode_pose_with_covariance(raw, ros1)
                    tips[t or int(t_bag)] = (T, C)
                elif topic == bb_topic:
                    t, F = wire.decode_pose_array(raw, ros1)
                    bbs[t or int(t_bag)] = F
                elif topic == state_topic:
                    dims, d = wire.decode_float64_array(raw, ros1)
                    k = int(dims[0][1]) if dims else 0
                    if len(d) != k + k * k:
                        raise wire.WireError(f"{len(d)} values for a state of {k} and its covariance")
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
                       truth_tip, truth_bb, topics=topics)
