"""Live UDP sensor packets: the codec, the receiver behind ``iscr-fusion track --udp HOST:PORT``,
and a small sender for tests (``python -m iscr_fusion.io.udp BAG --robot R.yaml --udp HOST:PORT``).

Packet format (version 1, little-endian; documented in ``datasets/README.md``)::

    offset  size  type     field
    0       4     char[4]  magic "ISCR"
    4       1     uint8    version = 1
    5       1     uint8    kind: 1 = strings, 2 = joints
    6       2     uint16   n, number of values
    8       4     uint32   sequence number (wraps)
    12      8     int64    stamp [ns]
    20      8 n   float64  values in description order (NaN: no reading)
    20+8n   4     uint32   CRC-32 (zlib.crc32) of bytes [0, 20 + 8 n)

Strings packets carry every string of every segment in chain order; joints packets the
revolute joints in chain order, then every tendon in chain order.  Malformed packets (size,
magic, version, kind, count or CRC wrong) are dropped and counted.
"""

from __future__ import annotations

import signal
import socket
import struct
import sys
import time
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..conventions import DEFAULT_GATE
from ..errors import IscrFusionError
from ..estimation.replay import EstimateRecorder
from ..estimation.tracker import Tracker, TrackEstimate
from ..estimation.types import Measurement, RunResult
from ..kinematics.robot import Robot
from .bags import Recording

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


def decode_packet(data: bytes, names: dict[int, list[str]]) -> Measurement:
    """Decode one packet into a :class:`Measurement` (``PacketError`` when malformed)."""
    if len(data) < _HEAD.size + 4:
        raise PacketError("too short")
    magic, version, kind, n, _seq, t_ns = _HEAD.unpack_from(data)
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
                       dict(zip(names[kind], vals.tolist())))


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


@dataclass
class LiveCounts:
    """What a live session keeps of its input: counts, not the messages (constant memory)."""

    path: Path
    n_messages: int = 0
    n_strings: int = 0
    unknown_names: dict[str, int] = field(default_factory=dict)

    def add(self, m: Measurement) -> None:
        """Count one message."""
        self.n_messages += 1
        self.n_strings += m.kind == "strings"


class _InterruptFlag:
    """While active (``with``), SIGINT sets ``raised`` instead of raising (in the main thread only)."""

    def __init__(self) -> None:
        self.raised = False
        self._old: object = None

    def __enter__(self) -> _InterruptFlag:
        import threading
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        self.raised = True

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)  # type: ignore[arg-type]


@dataclass
class LiveReceiver:
    """Listen on ``host:port`` and run a :class:`Tracker` on every valid packet.

    ``run`` returns a :class:`~iscr_fusion.estimation.types.RunResult` (one estimate per strings
    packet) and stops after ``max_packets`` datagrams, after ``idle_timeout`` s without one,
    or on Ctrl-C (KeyboardInterrupt), always with complete results.
    """

    robot: Robot
    host: str
    port: int
    motion: str = "random_walk"
    gate: float | None = DEFAULT_GATE
    iterations: int = 1
    tendon_bias: bool = False
    on_estimate: Callable[[TrackEstimate], None] | None = None
    on_status: Callable[[str], None] | None = None
    counts: dict[str, int] = field(default_factory=lambda: {"packets": 0, "malformed": 0})
    adaptive: bool = False

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            self.sock.bind((self.host, self.port))
        except OSError as exc:
            self.sock.close()
            raise IscrFusionError(f"cannot listen on {self.host}:{self.port} ({exc.strerror or exc})") from None
        self.port = self.sock.getsockname()[1]
        self.tracker = Tracker(self.robot, self.motion, self.tendon_bias, self.gate, self.iterations,
                               adaptive=self.adaptive)
        self.names = packet_names(self.robot)
        self.recording = LiveCounts(Path(f"udp://{self.host}:{self.port}"))
        self._estimates = 0

    def measurements(self, max_packets: int | None = None, idle_timeout: float | None = None) -> Iterator[Measurement]:
        """The valid packets as :class:`Measurement` s, as they arrive, until a stop condition
        (``max_packets`` datagrams, ``idle_timeout`` s without one, or Ctrl-C: SIGINT ends the
        stream at the next poll, so what was received is complete); nothing is kept but counts."""
        last = time.monotonic()
        reported = (0, 0.0)  # (packets, when)
        self.sock.settimeout(POLL_S)
        stop = _InterruptFlag()
        try:
            with stop:
                while (max_packets is None or self.counts["packets"] < max_packets) and not stop.raised:
                    now = time.monotonic()
                    if self.on_status is not None and self.counts["packets"] != reported[0] and \
                            now - reported[1] >= STATUS_EVERY_S:
                        self.on_status(self.status(self._estimates))
                        reported = (self.counts["packets"], now)
                    try:
                        data, _ = self.sock.recvfrom(65536)
                    except TimeoutError:
                        if idle_timeout is not None and time.monotonic() - last > idle_timeout:
                            break
                        continue
                    last = time.monotonic()
                    self.counts["packets"] += 1
                    try:
                        m = decode_packet(data, self.names)
                    except PacketError:
                        self.counts["malformed"] += 1
                        continue
                    self.recording.add(m)
                    self._estimates += m.kind == "strings"
                    yield m
        except KeyboardInterrupt:  # Ctrl-C outside the main thread's handler
            stop.raised = True
        finally:
            self.sock.close()
            if stop.raised:
                sys.stderr.write("iscr-fusion track: interrupted; writing outputs\n")

    def run(self, max_packets: int | None = None, idle_timeout: float | None = None) -> RunResult:
        """Receive until a stop condition and track every packet; see the class docstring."""
        tr = self.tracker
        res = RunResult("ekf (live udp)", [], [], [], tr.layout.n_q, tr.layout.names)
        recorder = EstimateRecorder(res, tr)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for m in self.measurements(max_packets, idle_timeout):
                recorder.before(m.t_ns)
                est = tr.fuse(m)
                recorder.after(m, est)
                if m.kind == "strings" and not est.refused and self.on_estimate is not None:
                    self.on_estimate(est)
        recorder.flush()
        res.elapsed_s = time.perf_counter() - t0
        res.counts = dict(tr.counts) | {"packets": self.counts["packets"], "malformed": self.counts["malformed"]}
        return res

    def status(self, estimates: int) -> str:
        """One line of counts for a live session."""
        return (f"{self.counts['packets']} packets ({self.counts['malformed']} malformed), "
                f"{estimates} estimates")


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
