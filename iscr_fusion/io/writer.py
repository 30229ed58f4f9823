"""Writing bags (``datasets/README.md`` sections 3, 4 and 8), with rosbags: estimate bags and
simulated recordings.

Every bag is written to a temporary path beside the target and moved into place only when
complete (:class:`BagWriter`); an existing output is refused unless ``force``; a failed run
leaves no partial file.  Messages are written as bytes: the estimate topics and ``/tf`` a chunk
of :data:`WRITE_CHUNK` estimates at a time (:class:`~iscr_fusion.io.messages.EstimateEncoder`,
:class:`~iscr_fusion.io.tf.TfWriter`), a simulated recording's messages from their pose rows
(:mod:`iscr_fusion.io.wire`).
"""

from __future__ import annotations

import itertools
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any, Literal, Protocol, TypeVar

import numpy as np

from .._typing import Array, IntArray
from ..conventions import (
    BAG_MARKER_RATE,
    EST_BACKBONE,
    EST_MARKERS,
    EST_SMOOTHED_BACKBONE,
    EST_SMOOTHED_STATE,
    EST_SMOOTHED_TIP,
    EST_STATE,
    EST_TIP,
    SIMULATED_LATENCY_NS,
    SMOOTHED_TOPICS,
    STORAGES,
    TF,
    TRUTH_BACKBONE,
    TRUTH_STATE,
    TRUTH_TIP,
)
from ..errors import BagError
from ..estimation.types import Estimate
from ..kinematics.robot import Robot
from . import wire
from .checks import ESTIMATE_TYPES
from .messages import EstimateEncoder, MessageBuilder, typestore

ROS2_BAG_VERSION: Literal[9] = 9
"""rosbag2 metadata version written."""
_CHUNK_CRC_OFFSET = 1 + 8 + 8 + 8 + 8
"""Byte offset of ``uncompressed_crc`` in an MCAP Chunk record (opcode, record length,
message start and end time, uncompressed size)."""


def _rosbag2_writer() -> Any:
    """rosbags' rosbag2 ``Writer`` whose MCAP storage writes each chunk's CRC-32 (rosbags writes 0,
    "no CRC", so that a flipped bit would go unnoticed): every MCAP reader that validates CRCs
    (rosbags itself, ``mcap`` with ``validate_crcs=True``) then refuses a damaged chunk."""
    from binascii import crc32

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.storage_mcap import McapWriter

    class CrcMcapWriter(McapWriter):
        def close_chunk(self) -> None:
            crc = crc32(self.chunk.bio.getbuffer())
            start = self.bio.tell()
            super().close_chunk()
            end = self.bio.tell()
            self.bio.seek(start + _CHUNK_CRC_OFFSET)
            self.bio.write(crc.to_bytes(4, "little"))
            self.bio.seek(end)

    class CrcWriter(Writer):
        STORAGE_PLUGINS = MappingProxyType({**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: CrcMcapWriter})

    return CrcWriter


class BagWriter(MessageBuilder):
    """Atomic bag writer (context manager) for ROS 2 mcap / sqlite3 folders and ROS 1 files.

    Messages are written as bytes (:meth:`write_raw`) or as message objects (:meth:`write`),
    built with :meth:`header`, :meth:`joint_state`, :meth:`pose_stamped`, ... from this
    writer's type store (:class:`~iscr_fusion.io.messages.MessageBuilder`; ROS 1 headers carry
    ``seq``), which holds the types the writers write (:func:`~iscr_fusion.io.messages.typestore`;
    register others with ``ts.register``).  On a clean exit the temporary output is renamed to
    ``path``; on an exception it is deleted.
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
        super().__init__(typestore(storage == "ros1"), storage == "ros1")
        # a private folder beside the target holds the bag under its final name: a ROS 2 bag's storage
        # file and the metadata it embeds then name the bag, not a temporary path (the same run
        # writes the same bytes wherever and whenever it runs)
        self._tmpdir = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        self._tmp = self._tmpdir / self.path.name
        self._writer: Any = None
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self._tmpdir.mkdir()
        if self.storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1
            self._writer = Writer1(self._tmp)
        else:
            from rosbags.rosbag2 import StoragePlugin
            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = _rosbag2_writer()(self._tmp, version=ROS2_BAG_VERSION, storage_plugin=plugin)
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
        os.replace(self._tmp, self.path)
        self._tmpdir.rmdir()

    def _discard(self) -> None:
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def _connection(self, topic: str, msgtype: str) -> Any:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts)
        return conn

    def declare(self, topic: str, msgtype: str) -> None:
        """Add ``topic`` (of ``msgtype``) now, so that it is in the bag even without messages."""
        self._connection(topic, msgtype)

    def write_raw(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None:
        """Write an already serialised message (:mod:`iscr_fusion.io.wire`) on ``topic``."""
        self._writer.write(self._connection(topic, msgtype), int(t_ns), data)

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Serialise and write ``msg`` on ``topic`` with receive time ``t_ns``."""
        data = self.ts.serialize_ros1(msg, msg.__msgtype__) if self.ros1 else \
            self.ts.serialize_cdr(msg, msg.__msgtype__)
        self.write_raw(topic, msg.__msgtype__, data, t_ns)

    def latch(self, topic: str, msgtype: str) -> None:
        """Open ``topic`` as latched, before its first message: transient-local durability in ROS 2
        (``ros2 bag play`` then serves it to late subscribers), ``latching=1`` in ROS 1."""
        if self.ros1:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts, latching=1)
            return
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
        zero = QosTime(0, 0)
        qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                  QosLiveliness.AUTOMATIC, zero, False)
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts,
                                                         offered_qos_profiles=[qos])


WRITE_CHUNK = 256
"""Estimates (or simulated samples) encoded together."""

_T = TypeVar("_T")


def _chunks(items: Iterable[_T], n: int) -> Iterator[list[_T]]:
    it = iter(items)
    while chunk := list(itertools.islice(it, n)):
        yield chunk


def write_estimates(path: str | Path, estimates: Iterable[Estimate], base_frame: str,
                    storage: str = "mcap", force: bool = False, robot: Robot | None = None,
                    truth: Path | None = None, sigma: float = 2.0, marker_rate: float = BAG_MARKER_RATE,
                    smoothed: bool = False) -> int:
    """Write estimates as in ``datasets/README.md`` section 4; returns the number written (of the
    EKF's stream when there are two).

    With ``robot``, also ``/robot_description`` and ``/tf`` (section 8, :mod:`iscr_fusion.io.tf`)
    and the RViz markers (``/iscr/estimate/markers``: backbone, ``sigma`` ellipsoids, string
    paths; at most ``marker_rate`` arrays per second of stamp time, :mod:`iscr_fusion.io.markers`).
    With ``truth`` (a simulated recording), its truth topics stamped from the first estimate to the
    last are copied in, in time order with the estimates (:mod:`iscr_fusion.io.truth`).
    With ``smoothed`` (``--lag S``), the estimates marked ``smoothed`` (the fixed-lag smoother's
    stream beside the EKF) go to ``/iscr/estimate/smoothed/{tip,backbone,state}``
    (:data:`~iscr_fusion.conventions.SMOOTHED_TOPICS`), in the same messages, their receive time
    their stamp; ``/tf`` and the markers follow the EKF's stream only.

    ``estimates`` may be a generator: it is consumed in chunks of :data:`WRITE_CHUNK`, each
    chunk's poses converted to pose rows in one vectorised call and each topic's messages of the
    chunk encoded together, and nothing else is kept, so a stream of any length is written in
    constant memory.  Per estimate, in this order: the truth up to its stamp, ``/tf``, tip,
    backbone, state, markers; ROS 1 header ``seq`` numbers count per topic from 1.
    """
    tf = None
    marks = None
    if robot is not None:
        from .markers import BagMarkers
        from .tf import TF_MESSAGE, TfWriter
        tf = TfWriter(robot)
    n = 0
    with BagWriter(path, storage, force) as w, _truth_source(truth) as truth_msgs:
        enc = EstimateEncoder(base_frame, w.ros1)
        for topic, types in ESTIMATE_TYPES.items():  # every topic, so that an empty run reads back
            if topic in (EST_TIP, EST_BACKBONE, EST_STATE):
                w.declare(topic, next(iter(types)))
                if smoothed:
                    w.declare(SMOOTHED_TOPICS[topic], next(iter(types)))
        if robot is not None:
            from .markers import MARKER_ARRAY, register_marker_types
            register_marker_types(w.ts, w.ros1)
            w.declare(EST_MARKERS, MARKER_ARRAY)
        pending = next(truth_msgs, None)
        k = len(tf.edges) if tf is not None else 0
        for both in _chunks(estimates, WRITE_CHUNK):
            chunk = _ekf_of(w, enc, both, smoothed)
            if not chunk:
                continue
            m = len(chunk)
            t, tips, backbones, states = _encoded(w, enc, chunk, EST_TIP, EST_BACKBONE)
            tfs: list[bytes] = []
            if tf is not None:
                tf.describe(w, int(t[0]))
                tfs = tf.messages(chunk, t, w.ros1, w.take_seqs(m * k, TF).reshape(m, k))
                if marks is None and robot is not None and len(chunk[0].backbone):
                    marks = BagMarkers(robot, max(2, len(chunk[0].backbone) // len(robot.segments)), sigma,
                                       marker_rate, base_frame)
            for i, ti in enumerate(t.tolist()):
                while pending is not None and pending.t_ns <= ti:
                    if n or i or pending.t_ns == ti:  # nothing before the first estimate
                        _write_truth(w, pending, base_frame)
                    pending = next(truth_msgs, None)
                if tfs:
                    w.write_raw(TF, TF_MESSAGE, tfs[i], ti)
                w.write_raw(EST_TIP, wire.POSE_WITH_COVARIANCE, tips[i], ti)
                w.write_raw(EST_BACKBONE, wire.POSE_ARRAY, backbones[i], ti)
                w.write_raw(EST_STATE, wire.FLOAT64_ARRAY, states[i], ti)
                if marks is not None and marks.due(ti):
                    w.write(EST_MARKERS, marks.message(w, chunk[i], EST_MARKERS), ti)
            n += m
    return n


@contextmanager
def _truth_source(path: Path | None) -> Iterator[Iterator[Any]]:
    """The truth messages of ``path`` (none without), the recording closed on leaving."""
    if path is None:
        yield iter(())
        return
    from .truth import truth_messages
    gen = truth_messages(Path(path))
    try:
        yield gen
    finally:
        gen.close()


def _write_truth(w: BagWriter, msg: Any, base_frame: str) -> None:
    from .truth import encode_truth
    msgtype, data = encode_truth(msg, base_frame, w.ros1, w.next_seq(msg.topic))
    w.write_raw(msg.topic, msgtype, data, msg.t_ns)


def _ekf_of(w: BagWriter, enc: EstimateEncoder, both: list[Estimate], smoothed: bool) -> list[Estimate]:
    """Write a chunk's smoothed estimates (``smoothed`` must then be set); its EKF estimates."""
    lagged = [e for e in both if e.smoothed]
    if lagged:
        if not smoothed:
            raise ValueError("smoothed estimates given without smoothed=True")
        _write_smoothed(w, enc, lagged)
    return [e for e in both if not e.smoothed]


def _encoded(w: BagWriter, enc: EstimateEncoder, chunk: list[Estimate], tip_topic: str,
             backbone_topic: str) -> tuple[IntArray, list[bytes], list[bytes], list[bytes]]:
    """A chunk's stamps and its tip, backbone and state messages, encoded in bulk (the poses of all
    its frames converted in one call; the headers' ``seq`` counted on the topics named)."""
    m = len(chunk)
    t = np.array([int(e.t_ns) for e in chunk], dtype=np.int64)
    counts = [len(e.backbone) for e in chunk]
    frames = np.concatenate([np.stack([e.tip for e in chunk])] + [e.backbone for e in chunk if len(e.backbone)])
    rows = wire.matrices_to_poses(frames)
    bbs = np.split(rows[m:], np.cumsum(counts)[:-1])
    tips = enc.tips(t, chunk, rows[:m], w.take_seqs(m, tip_topic))
    backbones = enc.backbones(t, bbs, w.take_seqs(m, backbone_topic))
    return t, tips, backbones, enc.states(chunk)


def _write_smoothed(w: BagWriter, enc: EstimateEncoder, chunk: list[Estimate]) -> None:
    """The smoothed stream's tip, backbone and state messages of a chunk (no ``/tf``)."""
    t, tips, backbones, states = _encoded(w, enc, chunk, EST_SMOOTHED_TIP, EST_SMOOTHED_BACKBONE)
    for i, ti in enumerate(t.tolist()):
        w.write_raw(EST_SMOOTHED_TIP, wire.POSE_WITH_COVARIANCE, tips[i], ti)
        w.write_raw(EST_SMOOTHED_BACKBONE, wire.POSE_ARRAY, backbones[i], ti)
        w.write_raw(EST_SMOOTHED_STATE, wire.FLOAT64_ARRAY, states[i], ti)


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
                                                    w.next_seq(topics[kind])), t_rx)
                if kind == 0:
                    w.write_raw(TRUTH_TIP, wire.POSE_STAMPED,
                                wire.encode_pose_stamped(t, frame, tip_rows[i], ros1, w.next_seq(TRUTH_TIP)), t_rx)
                    w.write_raw(TRUTH_BACKBONE, wire.POSE_ARRAY,
                                wire.encode_pose_array(t, frame, bb_rows[i], ros1, w.next_seq(TRUTH_BACKBONE)), t_rx)
                    if sim.truth_state is not None:
                        w.write_raw(TRUTH_STATE, wire.FLOAT64_ARRAY, wire.encode_float64_array(
                            [("state", robot.state_size)], sim.truth_state[ks[i]], ros1), t_rx)
                    i += 1
