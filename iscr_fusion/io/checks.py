"""Checks of what a bag holds before and while it is read (``datasets/README.md`` section 3).

* :func:`check_bag_path`: a bag is a regular file or a folder of regular files (a FIFO would
  block the reader forever), and not a live session's journal (said in one line);
* :func:`check_topic_types`: every topic the reader uses carries the message type it should
  (a ``std_msgs/msg/String`` on the strings topic is one line naming the topic, the type found
  and the type expected, not an ``AttributeError`` deep in the reader);
* :func:`audit_stamps`: the stamp policy (section 3) -- a stamp outside ``[0, 2^31 s)`` cannot
  be written to a ROS bag and is dropped; a stamp its topic already had is a duplicate and is
  dropped; a stamp earlier than the latest of its topic is kept and replayed in stamp order;
  each is counted for the summary.
"""

from __future__ import annotations

import math
import stat
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from ..conventions import EST_BACKBONE, EST_STATE, EST_TIP, SMOOTHED_TOPICS, TRUTH_BACKBONE, TRUTH_STATE, TRUTH_TIP
from ..errors import BagError
from ..estimation.models import SensorSuite, StateLayout
from ..estimation.types import Measurement
from ..kinematics.robot import Robot
from ..safeio import file_kind, stat_input, warn
from ..yamlio import cut

JOINT_STATE = "sensor_msgs/msg/JointState"
"""The message type of both sensor topics."""
TRUTH_TYPES = {TRUTH_TIP: {"geometry_msgs/msg/PoseStamped"}, TRUTH_BACKBONE: {"geometry_msgs/msg/PoseArray"},
               TRUTH_STATE: {"std_msgs/msg/Float64MultiArray"}}
"""Truth topics of simulated bags and their message types."""
_EKF_TYPES = {EST_TIP: {"geometry_msgs/msg/PoseWithCovarianceStamped"},
              EST_BACKBONE: {"geometry_msgs/msg/PoseArray"},
              EST_STATE: {"std_msgs/msg/Float64MultiArray"}}
ESTIMATE_TYPES = _EKF_TYPES | {SMOOTHED_TOPICS[k]: v for k, v in _EKF_TYPES.items()} | TRUTH_TYPES
"""Topics of an estimate bag (section 4: the EKF's, a fixed-lag smoother's), and the truth topics it
may carry, with their types."""
JOURNAL_MAGIC = b"ISCRJNL"
"""First bytes of a live session's journal of any format (:mod:`iscr_fusion.io.journal`: ``ISCRJNL1``,
``ISCRJNL2``), which is no bag."""
MAX_STAMP_NS = (1 << 31) * 1_000_000_000
"""Stamps must lie in ``[0, MAX_STAMP_NS)``: ROS 2 stamps have an int32 second (until 2038)
and receive times are unsigned."""
FAULT_LABELS = {"bad_stamp": "messages stamped outside [0, 2^31 s) (dropped)",
                "repeated_stamp": "messages repeating an earlier stamp of their topic (dropped)",
                "backwards": "messages stamped before the previous one of their topic (replayed in stamp order)",
                "non_finite": "NaN/inf readings (dropped)",
                "beyond_bound": "readings beyond their geometric bound (dropped)",
                "unknown": "readings with a name the description does not have (ignored)"}
"""What each count of :func:`audit_stamps` and :func:`check_readings` means (for the summary)."""


def check_bag_path(path: Path) -> None:
    """A bag must be a regular file (ROS 1) or a folder (ROS 2) whose entries are regular files."""
    st = stat_input(path, "bag", BagError)
    if stat.S_ISDIR(st.st_mode):
        try:
            entries = list(path.iterdir())
        except OSError as exc:
            raise BagError(f"{path}: cannot read bag folder ({exc.strerror or exc})") from None
        for e in entries:
            try:
                mode = e.stat().st_mode
            except OSError as exc:
                raise BagError(f"{e}: cannot read ({exc.strerror or exc})") from None
            if not stat.S_ISREG(mode) and not stat.S_ISDIR(mode):
                raise BagError(f"{e}: is a {file_kind(mode)}, not a bag file")
    elif not stat.S_ISREG(st.st_mode):
        raise BagError(f"{path}: is a {file_kind(st.st_mode)}, not a bag (a .bag file or a ROS 2 bag folder)")
    elif _starts_with(path, JOURNAL_MAGIC):
        raise BagError(f"{path}: is the journal of a live session, not a bag: recover it into a bag with "
                       f"'iscr-fusion track {path} --robot ROBOT.yaml --out BAG'")


def _starts_with(path: Path, magic: bytes) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False


def check_topic_types(path: Path, connections: Iterable[Any], expected: Mapping[str, set[str]]) -> None:
    """Every connection on a topic of ``expected`` must carry one of its message types."""
    for c in connections:
        want = expected.get(c.topic)
        if want is not None and c.msgtype not in want:
            raise BagError(f"{path}: topic {c.topic} carries {c.msgtype}, expected {' or '.join(sorted(want))}")


def stamp_ok(t_ns: int) -> bool:
    """Whether a stamp [ns] can be written to a bag (see :data:`MAX_STAMP_NS`)."""
    return 0 <= t_ns < MAX_STAMP_NS


def audit_stamps(measurements: list[Measurement]) -> tuple[list[Measurement], dict[str, int]]:
    """Apply the stamp policy (module docstring) to messages in record order.

    Returns the messages kept (still in record order) and the counts ``bad_stamp``,
    ``repeated_stamp`` and ``backwards`` (only those that are not zero).
    """
    kept: list[Measurement] = []
    seen: dict[str, set[int]] = {}
    latest: dict[str, int] = {}
    counts = {"bad_stamp": 0, "repeated_stamp": 0, "backwards": 0}
    for m in measurements:
        t = m.t_ns
        if not stamp_ok(t):
            counts["bad_stamp"] += 1
            continue
        stamps = seen.setdefault(m.kind, set())
        if t in stamps:
            counts["repeated_stamp"] += 1
            continue
        stamps.add(t)
        if t < latest.get(m.kind, t):
            counts["backwards"] += 1
        latest[m.kind] = max(t, latest.get(m.kind, t))
        kept.append(m)
    return kept, {k: v for k, v in counts.items() if v}


class StampPolicy:
    """The stamp policy of :func:`audit_stamps` for a stream, in constant memory.

    :meth:`arrive` sees each message in record order: a stamp outside ``[0, 2^31 s)`` is dropped
    (``bad_stamp``), and it tells whether the message is earlier than the latest of its topic.
    :meth:`emit` sees the messages after they were put in stamp order (the stream's reordering
    window): a stamp equal to the last one passed on for its topic is a repeat and is dropped
    (``repeated_stamp``); a kept message that arrived backwards is counted (``backwards``).  On
    a stream whose reordering window holds every out-of-order message this gives the counts and
    the messages of :func:`audit_stamps`.  :attr:`counts` holds the non-zero counts.
    """

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._latest: dict[str, int] = {}
        self._passed: dict[str, int] = {}

    def _add(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def arrive(self, m: Measurement) -> bool | None:
        """None to drop ``m`` (a bad stamp), else whether it arrived backwards."""
        t = m.t_ns
        if not stamp_ok(t):
            self._add("bad_stamp")
            return None
        latest = self._latest.get(m.kind, t)
        self._latest[m.kind] = max(t, latest)
        return t < latest

    def emit(self, m: Measurement, backwards: bool) -> bool:
        """Whether to pass ``m`` on (in stamp order); a repeated stamp is dropped."""
        if self._passed.get(m.kind) == m.t_ns:
            self._add("repeated_stamp")
            return False
        self._passed[m.kind] = max(m.t_ns, self._passed.get(m.kind, m.t_ns))
        if backwards:
            self._add("backwards")
        return True


class Audited(Protocol):
    """What :meth:`ReadingAudit.finish` counts into: a :class:`~iscr_fusion.io.reader.Recording` or a
    :class:`~iscr_fusion.io.stream.MeasurementStream`."""

    @property
    def path(self) -> Path: ...

    @property
    def faults(self) -> dict[str, int]: ...

    @property
    def unknown_names(self) -> dict[str, int]: ...


class AuditedRecording(Audited, Protocol):
    """An :class:`Audited` with its measurements in memory (a ``Recording``)."""

    @property
    def measurements(self) -> Sequence[Measurement]: ...


class ReadingAudit:
    """Counts, message by message, the readings every estimator drops (``non_finite``,
    ``beyond_bound``: the rule of :meth:`~iscr_fusion.estimation.models.SensorSuite.split`) and
    the usable ones (:attr:`usable`, and per topic kind :attr:`usable_of`, with the messages
    :attr:`messages_of`); for streams, where the messages are not held."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.bound = SensorSuite(StateLayout(robot)).bound
        self.non_finite = self.beyond = self.usable = 0
        self.usable_of = {"strings": 0, "joints": 0}
        self.messages_of = {"strings": 0, "joints": 0}

    def add(self, m: Measurement) -> None:
        """Count the readings of one message."""
        bound = self.bound
        usable = self.usable
        for name, v in m.readings.items():
            b = bound.get(name)
            if b is None:
                continue
            if not math.isfinite(v):
                self.non_finite += 1
            elif abs(v) > b:
                self.beyond += 1
            else:
                self.usable += 1
        if m.kind in self.messages_of:
            self.messages_of[m.kind] += 1
            self.usable_of[m.kind] += self.usable - usable

    def silent_faults(self, rec: Any) -> list[str]:
        """The faults a run survives but must say (``datasets/README.md`` section 5): a sensor topic
        the description reads with no message, and one whose messages hold no usable reading
        (every name another robot's, say); each one line naming the topic."""
        robot = self.robot
        expected = {"strings": bool(robot.string_names),
                    "joints": bool(robot.tendon_names or robot.joint_names)}
        alone = {"strings": "the joints and tendons alone", "joints": "the strings alone"}
        out = []
        for kind, topic in (("strings", robot.topics["strings"]), ("joints", robot.topics["joints"])):
            n = self.messages_of[kind]
            if not expected[kind] or (n and self.usable_of[kind]):
                continue
            if n == 0:
                out.append(f"{rec.path}: {topic} has no messages (in the time window): estimated from {alone[kind]}")
                continue
            some = ", ".join(cut(k, 40) for k in sorted(rec.unknown_names)[:3])
            out.append(f"{rec.path}: none of the {n} {topic} messages has a usable reading of {robot.name}'s "
                       f"sensors ({sum(rec.unknown_names.values())} readings with unknown names"
                       f"{' such as ' + some if some else ''}): estimated from {alone[kind]}; is it the right "
                       "robot description?")
        return out

    @property
    def faults(self) -> dict[str, int]:
        """The non-zero counts ``non_finite`` and ``beyond_bound``."""
        return {k: v for k, v in (("non_finite", self.non_finite), ("beyond_bound", self.beyond)) if v}

    def finish(self, rec: Audited) -> None:
        """Count the faults into ``rec.faults`` (with the unknown names of ``rec.unknown_names``),
        say the :meth:`silent_faults` (one warning line each, on stderr) and refuse (``BagError``)
        a recording in which no reading is usable."""
        faults = self.faults
        unknown = sum(rec.unknown_names.values())
        rec.faults.update(faults | ({"unknown": unknown} if unknown else {}))
        if self.usable:
            for line in self.silent_faults(rec):
                warn(line)
        if self.usable == 0:
            some = ", ".join(cut(k, 40) for k in sorted(rec.unknown_names)[:3])
            raise BagError(f"{rec.path}: no usable reading for {self.robot.name} ({unknown} with unknown names"
                           f"{' such as ' + some if some else ''}, {faults.get('non_finite', 0)} NaN/inf, "
                           f"{faults.get('beyond_bound', 0)} beyond their bound): is it the right robot "
                           "description?")


def reading_faults(robot: Robot, measurements: Iterable[Measurement]) -> tuple[dict[str, int], int]:
    """Counts of the readings every estimator drops (``non_finite``, ``beyond_bound``: the rule of
    :meth:`~iscr_fusion.estimation.models.SensorSuite.split`), and the number of usable readings."""
    audit = ReadingAudit(robot)
    for m in measurements:
        audit.add(m)
    return audit.faults, audit.usable


def check_readings(robot: Robot, rec: AuditedRecording) -> None:
    """Count the faults of a :class:`~iscr_fusion.io.reader.Recording`'s readings into its ``faults``
    and refuse (``BagError``) one in which no reading is usable."""
    audit = ReadingAudit(robot)
    for m in rec.measurements:
        audit.add(m)
    audit.finish(rec)
