"""Live UDP sensor packets: the codec, the receiver behind ``iscr-fusion track --udp HOST:PORT``,
and a small sender for tests (``python -m iscr_fusion.io.udp BAG --robot R.yaml --udp HOST:PORT``).

Packet format (version 1, little-endian; documented in ``datasets/README.md``)::

    offset  size  type     field
    0       4     char[4]  magic "ISCR"
    4       1     uint8    version = 1
    5       1     uint8    kind: 1 = strings, 2 = joints
    6       2     uint16   n, number of values
    8       4     uint32   sequence number: +1 per packet over both kinds (wraps)
    12      8     int64    stamp [ns]
    20      8 n   float64  values in description order (NaN: no reading)
    20+8n   4     uint32   CRC-32 (zlib.crc32) of bytes [0, 20 + 8 n)

Strings packets carry every string of every segment in chain order; joints packets the
revolute joints in chain order, then every tendon in chain order.  Malformed packets (size,
magic, version, kind, count or CRC wrong) are dropped and counted; the sequence numbers count
the packets lost, duplicated or reordered, the stamps those outside ``[0, 2^31 s)`` or repeated
(:class:`PacketDecoder`, ``datasets/README.md`` section 7).
"""

from __future__ import annotations

import queue
import socket
import struct
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import IscrFusionError
from ..estimation.online import OnlineSession
from ..estimation.tracker import TrackEstimate
from ..estimation.types import Measurement, RunResult
from ..kinematics.robot import Robot
from .bags import Recording
from .checks import stamp_ok

MAGIC = b"ISCR"
VERSION = 1
KIND_STRINGS = 1
KIND_JOINTS = 2
_HEAD = struct.Struct("<4sBBHIq")


RECEIVE_BUFFER_BYTES = 4 << 20
"""Socket receive buffer requested by the receiver."""
POLL_S = 0.1
"""The receiver wakes this often to check its stop conditions [s]."""
STATUS_EVERY_S = 1.0
"""A live session reports its counts at most this often [s] (when they changed)."""
MAX_BACKLOG = 1_000_000
"""Datagrams queued for the tracker at most (about 200 MB); more are journalled but not tracked
(counted ``backlog_overflow``)."""


def packet_names(robot: Robot) -> dict[int, list[str]]:
    """The value order of each packet kind."""
    return {KIND_STRINGS: list(robot.string_names), KIND_JOINTS: robot.joint_names + robot.tendon_names}


def encode_packet(kind: int, seq: int, t_ns: int, values: Iterable[float]) -> bytes:
    """One packet (see the module docstring)."""
    vals = np.asarray(list(values), dtype="<f8")
    body = _HEAD.pack(MAGIC, VERSION, kind, len(vals), seq & 0xFFFFFFFF, int(t_ns)) + vals.tobytes()
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


class PacketError(ValueError):
    """A malformed packet."""


def decode_packet_seq(data: bytes, names: dict[int, list[str]]) -> tuple[Measurement, int]:
    """Decode one packet into a :class:`Measurement` and its sequence number (``PacketError``
    when malformed)."""
    if len(data) < _HEAD.size + 4:
        raise PacketError("too short")
    magic, version, kind, n, seq, t_ns = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise PacketError("bad magic")
    if version != VERSION:
        raise PacketError(f"unsupported version {version}")
    if kind not in names:
        raise PacketError(f"unknown kind {kind}")
    if len(data) != _HEAD.size + 8 * n + 4:
        raise PacketError("length does not match the value count")
    (crc,) = struct.unpack_from("<I", data, len(data) - 4)
    if zlib.crc32(data[:-4]) & 0xFFFFFFFF != crc:
        raise PacketError("CRC mismatch")
    if n != len(names[kind]):
        raise PacketError(f"{n} values, the description has {len(names[kind])}")
    vals = np.frombuffer(data, dtype="<f8", count=n, offset=_HEAD.size)
    return Measurement(int(t_ns), "strings" if kind == KIND_STRINGS else "joints",
                       dict(zip(names[kind], vals.tolist()))), int(seq)


def decode_packet(data: bytes, names: dict[int, list[str]]) -> Measurement:
    """Decode one packet into a :class:`Measurement` (``PacketError`` when malformed)."""
    return decode_packet_seq(data, names)[0]


class PacketDecoder:
    """Datagrams to :class:`Measurement` s in arrival order, with the live rules (section 7).

    Counts: ``packets`` (datagrams), ``malformed``; from the sequence numbers (one counter over
    both kinds, wrapping at 2^32): ``lost`` (numbers that never arrived intact; a late packet
    that fills a gap is taken back), ``duplicate`` (a number just seen: dropped) and
    ``reordered`` (arrived after a later number); from the stamps: ``bad_stamp`` (outside
    ``[0, 2^31 s)``, dropped) and ``repeated_stamp`` (the stamp of the previous packet of its
    kind, dropped).  Live and journal replay (:func:`~iscr_fusion.io.journal.read_journal`)
    decode with this same class, so they give the same measurements.
    """

    def __init__(self, robot: Robot) -> None:
        self.names = packet_names(robot)
        self.counts = {"packets": 0, "malformed": 0, "lost": 0, "duplicate": 0, "reordered": 0,
                       "bad_stamp": 0, "repeated_stamp": 0}
        self._next: int | None = None
        self._latest: dict[str, int] = {}

    def decode(self, data: bytes) -> Measurement | None:
        """The measurement of one datagram, or None (counted) when it is dropped."""
        c = self.counts
        c["packets"] += 1
        try:
            m, seq = decode_packet_seq(data, self.names)
        except PacketError:
            c["malformed"] += 1
            return None
        if self._next is not None:
            gap = (seq - self._next) & 0xFFFFFFFF
            if gap == 0xFFFFFFFF:  # the number just seen
                c["duplicate"] += 1
                return None
            if gap < 1 << 31:
                c["lost"] += gap
                self._next = (seq + 1) & 0xFFFFFFFF
            else:  # an earlier number, counted lost when the gap was seen
                c["reordered"] += 1
                c["lost"] = max(c["lost"] - 1, 0)
        else:
            self._next = (seq + 1) & 0xFFFFFFFF
        if not stamp_ok(m.t_ns):
            c["bad_stamp"] += 1
            return None
        if self._latest.get(m.kind) == m.t_ns:
            c["repeated_stamp"] += 1
            return None
        self._latest[m.kind] = m.t_ns
        return m

    def faults(self) -> dict[str, int]:
        """The counts, for a :class:`~iscr_fusion.io.bags.Recording`'s ``faults``."""
        return dict(self.counts)


def recording_packets(robot: Robot, measurements: Iterable[Measurement] | Recording) -> list[bytes]:
    """The packets a microcontroller would have sent for a recording (missing readings as NaN)."""
    names = packet_names(robot)
    out = []
    msgs = measurements.measurements if isinstance(measurements, Recording) else measurements
    for seq, m in enumerate(msgs):
        kind = KIND_STRINGS if m.kind == "strings" else KIND_JOINTS
        out.append(encode_packet(kind, seq, m.t_ns, [m.readings.get(n, np.nan) for n in names[kind]]))
    return out


def send_packets(packets: Iterable[bytes], host: str, port: int, pause_s: float = 2e-4) -> int:
    """Send packets over UDP (loopback in tests), pausing between them; returns the count."""
    n = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for p in packets:
            s.sendto(p, (host, port))
            n += 1
            if pause_s:
                time.sleep(pause_s)
    return n


def send_at_rate(packets: Iterable[bytes], host: str, port: int, rate_hz: float) -> int:
    """Send packets at ``rate_hz`` on average (paced in bursts of 1 ms); returns the count."""
    n = 0
    t0 = time.perf_counter()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for p in packets:
            s.sendto(p, (host, port))
            n += 1
            ahead = n / rate_hz - (time.perf_counter() - t0)
            if ahead > 1e-3:
                time.sleep(ahead)
    return n


class _Reader(threading.Thread):
    """Drains the socket into a queue as fast as datagrams arrive (the tracker may lag behind),
    journalling each one; stops after ``max_packets``, ``idle_timeout`` s of silence or
    :meth:`stop`."""

    def __init__(self, sock: socket.socket, journal: Callable[[bytes], None] | None,
                 max_packets: int | None, idle_timeout: float | None) -> None:
        super().__init__(name="iscr-udp-reader", daemon=True)
        self.sock = sock
        self.journal = journal
        self.max_packets = max_packets
        self.idle_timeout = idle_timeout
        self.queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.received = 0
        self.overflow = 0
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        last = time.monotonic()
        self.sock.settimeout(POLL_S)
        try:
            while not self._halt.is_set() and (self.max_packets is None or self.received < self.max_packets):
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    if self.idle_timeout is not None and time.monotonic() - last > self.idle_timeout:
                        break
                    continue
                except OSError:
                    break
                last = time.monotonic()
                self.received += 1
                if self.journal is not None:
                    self.journal(data)
                if self.queue.qsize() >= MAX_BACKLOG:
                    self.overflow += 1
                    continue
                self.queue.put(data)
        finally:
            self.queue.put(None)  # end of the session


@dataclass
class LiveCounts:
    """What a streamed live session keeps of its input: counts, not the messages (constant memory)."""

    path: Path
    n_messages: int = 0
    n_strings: int = 0
    unknown_names: dict[str, int] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)

    def add(self, m: Measurement) -> None:
        """Count one message."""
        self.n_messages += 1
        self.n_strings += m.kind == "strings"


@dataclass
class LiveReceiver:
    """Listen on ``host:port``, decode every datagram and hand the valid packets on.

    A reader thread drains the socket into a queue (journalling every datagram through
    ``journal``) while this thread decodes them (:class:`PacketDecoder`), so a burst faster than
    the tracker is queued, not dropped by the kernel.  The receiver only receives and decodes:
    :meth:`measurements` yields the valid packets as they arrive, and :meth:`run` feeds them to an
    :class:`~iscr_fusion.estimation.online.OnlineSession` (the one online loop; ``track --udp``
    feeds a streamed one and writes its estimates in one pass), showing each estimate to
    ``on_estimate``.  Both stop after ``max_packets`` datagrams, after ``idle_timeout`` s without
    one, or when ``stop`` is set (``track --udp`` sets it on Ctrl-C or SIGTERM; a
    KeyboardInterrupt also stops it);
    the packets received until then are all passed on, so the results are complete.
    ``keep``: :attr:`recording` holds the messages (a :class:`~iscr_fusion.io.bags.Recording`,
    for outputs drawn from the whole session), else only their counts (:class:`LiveCounts`).
    """

    robot: Robot
    host: str
    port: int
    on_estimate: Callable[[TrackEstimate], None] | None = None
    on_status: Callable[[str], None] | None = None
    journal: Callable[[bytes], None] | None = None
    counts: dict[str, int] = field(default_factory=lambda: {"packets": 0, "malformed": 0})
    keep: bool = True

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            self.sock.bind((self.host, self.port))
        except (OSError, OverflowError) as exc:
            self.sock.close()
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise IscrFusionError(f"cannot listen on {self.host}:{self.port} ({reason})") from None
        self.port = self.sock.getsockname()[1]
        self.decoder = PacketDecoder(self.robot)
        self.counts = self.decoder.counts
        self.names = self.decoder.names
        where = Path(f"udp://{self.host}:{self.port}")
        self.recording: Recording | LiveCounts = Recording(where) if self.keep else LiveCounts(where)
        self._estimates = 0

    def measurements(self, max_packets: int | None = None, idle_timeout: float | None = None,
                     stop: threading.Event | None = None) -> Iterator[Measurement]:
        """The valid packets as :class:`Measurement` s, as they arrive, until a stop condition
        (see the class docstring); the packet counts end in ``recording.faults``."""
        reader = _Reader(self.sock, self.journal, max_packets, idle_timeout)
        reported = (0, 0.0)  # (packets, when)
        reader.start()
        interrupted = False
        try:
            while True:
                if stop is not None and stop.is_set() and not interrupted:
                    interrupted = True
                    reader.stop()
                try:
                    data = reader.queue.get(timeout=POLL_S)
                except queue.Empty:
                    data = b""
                except KeyboardInterrupt:
                    interrupted = True
                    reader.stop()
                    continue
                if data is None:
                    break
                if data:
                    m = self.decoder.decode(data)
                    if m is not None:
                        rec = self.recording
                        if isinstance(rec, Recording):
                            rec.measurements.append(m)
                        else:
                            rec.add(m)
                        self._estimates += m.kind == "strings"
                        yield m
                now = time.monotonic()
                if self.on_status is not None and self.counts["packets"] != reported[0] and \
                        now - reported[1] >= STATUS_EVERY_S:
                    self.on_status(self.status(self._estimates))
                    reported = (self.counts["packets"], now)
        finally:
            reader.stop()
            reader.join()
            self.sock.close()
            self.counts["backlog_overflow"] = reader.overflow
            self.recording.faults.update({k: v for k, v in self.counts.items() if v})
            if interrupted:
                sys.stderr.write("iscr-fusion track: interrupted; writing outputs\n")
                sys.stderr.flush()

    def run(self, session: OnlineSession, max_packets: int | None = None, idle_timeout: float | None = None,
            stop: threading.Event | None = None) -> RunResult:
        """Receive until a stop condition (see the class docstring), feeding ``session`` every valid
        packet and showing each estimate as it becomes final; the session's result with the
        packet counts (:meth:`finish`)."""
        for est in session.run(self.measurements(max_packets, idle_timeout, stop)):
            if isinstance(est, TrackEstimate):  # (a session's smoothed stream, --lag, is shown by its caller)
                self.show(est)
        self.finish(session.result)
        return session.result

    def show(self, est: TrackEstimate) -> None:
        """Feed ``on_estimate`` (a viewer); when it fails, tracking goes on without it (counted)."""
        if self.on_estimate is None:
            return
        try:
            self.on_estimate(est)
        except (RuntimeError, OSError, IscrFusionError) as exc:  # the viewer failed: tracking goes on
            self.on_estimate = None
            self.counts["viewer_failed"] = 1
            self.recording.faults["viewer_failed"] = 1
            if self.on_status is not None:
                self.on_status(f"the viewer failed ({exc}); tracking goes on without it")

    def finish(self, res: RunResult) -> None:
        """The packet counts into ``res`` (a finished session's result, after :meth:`measurements` ended)."""
        res.counts |= {k: v for k, v in self.counts.items() if k in ("packets", "malformed", "lost") or v}

    def status(self, estimates: int) -> str:
        """One line of counts for a live session."""
        return (f"{self.counts['packets']} packets ({self.counts['malformed']} malformed, "
                f"{self.counts['lost']} lost), {estimates} estimates")


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port), ``IscrFusionError`` if malformed."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise IscrFusionError(f"--udp needs HOST:PORT, got {text!r}")
    return host, int(port)


def _main(argv: list[str] | None = None) -> int:
    """``python -m iscr_fusion.io.udp BAG --robot R.yaml --udp HOST:PORT``: replay a bag as UDP packets."""
    import argparse

    from .bags import read_for_robot
    p = argparse.ArgumentParser(prog="python -m iscr_fusion.io.udp",
                                description="send a recording as UDP sensor packets")
    p.add_argument("bag", type=Path)
    p.add_argument("--robot", type=Path, required=True)
    p.add_argument("--udp", required=True, metavar="HOST:PORT")
    p.add_argument("--pause", type=float, default=2e-4, help="seconds between packets")
    a = p.parse_args(argv)
    try:
        robot = Robot.from_yaml(a.robot)
        host, port = parse_host_port(a.udp)
        n = send_packets(recording_packets(robot, read_for_robot(a.bag, robot).measurements), host, port, a.pause)
    except IscrFusionError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    print(f"sent {n} packets to {host}:{port}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
