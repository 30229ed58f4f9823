"""Live UDP sensor packets: the codec, the sender checks, the receiver behind
``iscr-fusion track --udp HOST:PORT``, and a small sender for tests
(``python -m iscr_fusion.io.udp BAG --robot R.yaml --udp HOST:PORT [--key FILE]``).

Packet formats (little-endian; documented in ``datasets/README.md`` section 7)::

    version 1 (CRC, unauthenticated)          version 2 (HMAC-SHA256, with --key)
    offset size type     field                offset size type     field
    0      4    char[4]  magic "ISCR"         0      4    char[4]  magic "ISCR"
    4      1    uint8    version = 1          4      1    uint8    version = 2
    5      1    uint8    kind (1 strings,     5      1    uint8    kind
                         2 joints)            6      2    uint16   n
    6      2    uint16   n, number of values  8      4    uint32   stream id (random per sender start)
    8      4    uint32   sequence number      12     4    uint32   sequence number
    12     8    int64    stamp [ns]           16     8    int64    stamp [ns]
    20     8 n  float64  values               24     8 n  float64  values
    20+8n  4    uint32   CRC-32 of [0, 20+8n) 24+8n  32   bytes    HMAC-SHA256(key, [0, 24+8n))

Strings packets carry every string of every segment in chain order; joints packets the
revolute joints in chain order, then every tendon in chain order.

Every datagram is checked by :class:`SenderGate` (in the receiver's reader thread, before it is
journalled) and given a :data:`VERDICTS` entry: from an address outside ``--allow`` (default:
loopback only) ``not_allowed``; of a wrong size, magic, version, kind, count or CRC (an empty
datagram included) ``malformed``; with ``--key``, a version-1 packet, and without ``--key``, a
version-2 packet (its tag cannot be checked), ``unauthenticated``; a version-2 packet whose tag
is wrong ``forged``; a sequence number of its stream already seen, or older than the
:data:`REPLAY_WINDOW` numbers below the highest, ``replayed`` (version 1: a number outside the
window either way, until the next one continues from it, see :class:`ReplayWindow`).  Only ``accepted`` ones go on to
the :class:`PacketDecoder` (the live rules: lost and reordered sequence numbers, the stamp
policy and the session clock of :mod:`iscr_fusion.estimation.clock`); every datagram is
counted, and the dropped ones also by sender (``faults`` keys ``sender <addr>:<port> <verdict>``).
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import queue
import socket
import struct
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import IscrFusionError
from ..estimation.clock import StampClock
from ..estimation.online import OnlineSession
from ..estimation.tracker import TrackEstimate
from ..estimation.types import Measurement, RunResult
from ..kinematics.robot import Robot
from .bags import Recording
from .checks import stamp_ok

MAGIC = b"ISCR"
VERSION = 1
"""The unauthenticated (CRC) packet version."""
VERSION_HMAC = 2
"""The authenticated (HMAC-SHA256) packet version."""
KIND_STRINGS = 1
KIND_JOINTS = 2
_HEAD = struct.Struct("<4sBBHIq")
_HEAD2 = struct.Struct("<4sBBHIIq")
TAG_BYTES = 32
"""Length of a version-2 packet's HMAC-SHA256 tag."""
MIN_KEY_BYTES = 16
"""Shortest ``--key`` file accepted [bytes]."""
MAX_KEY_BYTES = 4096
"""Longest ``--key`` file accepted [bytes]."""
REPLAY_WINDOW = 1024
"""Sequence numbers of a stream remembered below its highest: a number seen, or older than
these, is ``replayed``."""
MAX_STREAMS = 64
"""Streams (version-2 stream ids) whose replay windows are kept (the least recent forgotten)."""
MAX_SENDERS = 64
"""Senders counted by name in the summary; later ones are counted as ``other senders``."""
LOOPBACK = ("127.0.0.0/8", "::1/128")
"""The default ``--allow``: packets from this host only."""

VERDICTS = ("accepted", "not_allowed", "malformed", "unauthenticated", "forged", "replayed")
"""What :class:`SenderGate` says of a datagram (its index is the journal's verdict byte)."""
ACCEPTED, NOT_ALLOWED, MALFORMED, UNAUTHENTICATED, FORGED, REPLAYED = range(len(VERDICTS))

Address = tuple[str, int]
"""A sender: (IP address text, port)."""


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


def encode_packet(kind: int, seq: int, t_ns: int, values: Iterable[float], key: bytes | None = None,
                  stream: int = 0) -> bytes:
    """One packet (see the module docstring): version 1 (CRC) without ``key``, else version 2
    (``stream`` id, HMAC-SHA256 tag with ``key``)."""
    vals = np.asarray(list(values), dtype="<f8")
    if key is None:
        body = _HEAD.pack(MAGIC, VERSION, kind, len(vals), seq & 0xFFFFFFFF, int(t_ns)) + vals.tobytes()
        return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)
    body = _HEAD2.pack(MAGIC, VERSION_HMAC, kind, len(vals), stream & 0xFFFFFFFF, seq & 0xFFFFFFFF,
                       int(t_ns)) + vals.tobytes()
    return body + hmac.digest(key, body, "sha256")


def new_stream_id() -> int:
    """A random stream id for a sender that starts (version 2)."""
    return int.from_bytes(os.urandom(4), "little")


def load_key(path: Path) -> bytes:
    """The shared key of ``--key FILE``: the file's bytes, exactly (``IscrFusionError`` when it
    cannot be read or is shorter than :data:`MIN_KEY_BYTES` or longer than :data:`MAX_KEY_BYTES`).
    Make one with ``head -c 32 /dev/urandom > robot.key``."""
    try:
        with open(path, "rb") as f:
            key = f.read(MAX_KEY_BYTES + 1)
    except OSError as exc:
        raise IscrFusionError(f"--key {path}: cannot read ({exc.strerror or exc})") from None
    if not MIN_KEY_BYTES <= len(key) <= MAX_KEY_BYTES:
        raise IscrFusionError(f"--key {path}: a key has {MIN_KEY_BYTES} to {MAX_KEY_BYTES} bytes, this file "
                              f"{'more' if len(key) > MAX_KEY_BYTES else len(key)} (make one with "
                              f"'head -c 32 /dev/urandom > {path}')")
    return key


Network = ipaddress.IPv4Network | ipaddress.IPv6Network


def parse_allow(texts: Sequence[str] | None) -> list[Network]:
    """``--allow ADDR[/MASK]`` (repeatable) as networks; none given: :data:`LOOPBACK`
    (``IscrFusionError`` for one that is not an address or network)."""
    out: list[Network] = []
    for text in texts or LOOPBACK:
        try:
            out.append(ipaddress.ip_network(text.strip(), strict=False))
        except ValueError:
            shown = text if len(text) <= 60 else text[:57] + "..."
            raise IscrFusionError(f"--allow needs ADDR or ADDR/MASK (e.g. 192.168.1.20 or 10.0.0.0/24), "
                                  f"got {shown!r}") from None
    return out


def describe_allow(nets: Sequence[Network]) -> str:
    """``127.0.0.0/8, ::1/128``."""
    return ", ".join(str(n) for n in nets)


def sender_text(addr: Address) -> str:
    """``127.0.0.1:5000`` / ``[::1]:5000``."""
    host, port = addr
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class PacketError(ValueError):
    """A malformed packet."""


def _parse(data: bytes, names: dict[int, list[str]], check_crc: bool = True) -> tuple[int, int, int, int, int, int]:
    """(version, kind, n, stream, seq, stamp) of a well-formed packet (``PacketError`` otherwise);
    a version-2 packet's tag is not checked here (:class:`SenderGate` does)."""
    if len(data) < 6:
        raise PacketError("too short")
    if data[:4] != MAGIC:
        raise PacketError("bad magic")
    version = data[4]
    if version == VERSION:
        if len(data) < _HEAD.size + 4:
            raise PacketError("too short")
        _, _, kind, n, seq, t_ns = _HEAD.unpack_from(data)
        stream, size = 0, _HEAD.size + 8 * n + 4
    elif version == VERSION_HMAC:
        if len(data) < _HEAD2.size + TAG_BYTES:
            raise PacketError("too short")
        _, _, kind, n, stream, seq, t_ns = _HEAD2.unpack_from(data)
        size = _HEAD2.size + 8 * n + TAG_BYTES
    else:
        raise PacketError(f"unsupported version {version}")
    if kind not in names:
        raise PacketError(f"unknown kind {kind}")
    if len(data) != size:
        raise PacketError("length does not match the value count")
    if version == VERSION and check_crc:
        (crc,) = struct.unpack_from("<I", data, len(data) - 4)
        if zlib.crc32(data[:-4]) & 0xFFFFFFFF != crc:
            raise PacketError("CRC mismatch")
    if n != len(names[kind]):
        raise PacketError(f"{n} values, the description has {len(names[kind])}")
    return version, kind, n, stream, seq, t_ns


def decode_packet_seq(data: bytes, names: dict[int, list[str]]) -> tuple[Measurement, int]:
    """Decode one well-formed packet (either version; a version-2 tag is not checked: see
    :class:`SenderGate`) into a :class:`Measurement` and its sequence number (``PacketError``
    when malformed)."""
    version, kind, n, _, seq, t_ns = _parse(data, names)
    offset = _HEAD.size if version == VERSION else _HEAD2.size
    vals = np.frombuffer(data, dtype="<f8", count=n, offset=offset)
    return Measurement(int(t_ns), "strings" if kind == KIND_STRINGS else "joints",
                       dict(zip(names[kind], vals.tolist()))), int(seq)


def decode_packet(data: bytes, names: dict[int, list[str]]) -> Measurement:
    """Decode one packet into a :class:`Measurement` (``PacketError`` when malformed)."""
    return decode_packet_seq(data, names)[0]


class ReplayWindow:
    """The sequence numbers of one stream seen so far: the highest and a bitmask of the
    :data:`REPLAY_WINDOW` below it (numbers compare modulo 2^32, as they wrap).

    A number seen, or behind the window, is a replay.  A number ahead of the highest moves the
    window on.  ``confirm_far`` (version 1, whose numbers start again when the sender restarts,
    and which anyone allowed can send): a number outside the window either way is dropped
    unless the one before it was such a number and it continues from it (ahead of it by less
    than the window); then the window moves there (a sender that restarted or lost many packets
    costs one packet), so no single packet can move the window far ahead and make the real
    packets look replayed.
    """

    def __init__(self, confirm_far: bool = False) -> None:
        self.confirm_far = confirm_far
        self.highest: int | None = None
        self.mask = 0  # bit k: highest - k seen
        self._far: int | None = None

    def _move(self, seq: int) -> None:
        assert self.highest is not None
        ahead = (seq - self.highest) & 0xFFFFFFFF
        self.mask = ((self.mask << ahead) | 1) & ((1 << REPLAY_WINDOW) - 1) if ahead < REPLAY_WINDOW else 1
        self.highest = seq

    def admit(self, seq: int) -> bool:
        """Whether ``seq`` is new (then it is marked seen); False for a replay."""
        if self.highest is None:
            self.highest, self.mask = seq, 1
            return True
        ahead = (seq - self.highest) & 0xFFFFFFFF
        back = (self.highest - seq) & 0xFFFFFFFF
        if 0 < ahead < 1 << 31 and (ahead < REPLAY_WINDOW or not self.confirm_far):
            self._move(seq)
            self._far = None
            return True
        if back < REPLAY_WINDOW:
            if self.mask >> back & 1:
                return False
            self.mask |= 1 << back
            self._far = None
            return True
        if self.confirm_far:  # outside the window: believed when the next number continues from it
            far, self._far = self._far, seq
            if far is not None and 0 < (seq - far) & 0xFFFFFFFF < REPLAY_WINDOW:
                self.highest, self.mask, self._far = far, 1, None
                self._move(seq)
                return True
        return False


class SenderGate:
    """Checks every datagram's sender before it is journalled or decoded (module docstring).

    Parameters
    ----------
    names : the value order of each packet kind (:func:`packet_names`).
    allow : the networks packets may come from (:func:`parse_allow`).
    key : the shared key (``--key``): only version-2 packets with a valid tag are accepted;
        None: only version-1 packets.
    """

    def __init__(self, names: dict[int, list[str]], allow: Sequence[Network] | None = None,
                 key: bytes | None = None) -> None:
        self.names = names
        self.allow = list(allow) if allow is not None else parse_allow(None)
        self.key = key
        self._windows: dict[int, ReplayWindow] = {}
        self._allowed: dict[str, bool] = {}

    def allowed(self, host: str) -> bool:
        """Whether ``host`` is in :attr:`allow` (an IPv4-mapped IPv6 address as its IPv4 address;
        the answers for the last :data:`MAX_SENDERS` hosts are remembered)."""
        known = self._allowed.get(host)
        if known is not None:
            return known
        try:
            ip = ipaddress.ip_address(host.split("%", 1)[0])
        except ValueError:
            ok = False
        else:
            if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
                ip = ip.ipv4_mapped
            ok = any(ip in net for net in self.allow)
        if len(self._allowed) >= MAX_SENDERS:
            self._allowed.clear()
        self._allowed[host] = ok
        return ok

    def check(self, data: bytes, sender: Address) -> int:
        """The verdict (an index of :data:`VERDICTS`) on one datagram from ``sender``."""
        if not self.allowed(sender[0]):
            return NOT_ALLOWED
        try:
            version, _, _, stream, seq, _ = _parse(data, self.names)
        except PacketError:
            return MALFORMED
        if (version == VERSION_HMAC) != (self.key is not None):
            return UNAUTHENTICATED
        if self.key is not None:
            tag = hmac.digest(self.key, data[:-TAG_BYTES], "sha256")
            if not hmac.compare_digest(tag, data[-TAG_BYTES:]):
                return FORGED
        window = self._windows.pop(stream, None) or ReplayWindow(confirm_far=version == VERSION)
        self._windows[stream] = window  # the most recent stream last
        if len(self._windows) > MAX_STREAMS:
            del self._windows[next(iter(self._windows))]
        return ACCEPTED if window.admit(seq) else REPLAYED


class PacketDecoder:
    """Datagrams to :class:`Measurement` s in arrival order, with the live rules (section 7).

    :meth:`decode` takes each datagram with its arrival time [ns], the :class:`SenderGate`'s
    verdict and its sender.  Counts: ``packets`` (every datagram), each dropped verdict
    (``not_allowed``, ``malformed``, ``unauthenticated``, ``forged``, ``replayed``; also by
    sender in :attr:`senders`); from the sequence numbers of the accepted packets (one counter
    over both kinds, wrapping at 2^32; a new version-2 stream id starts counting again):
    ``lost`` (numbers that never arrived intact; a late packet that fills a gap is taken back)
    and ``reordered`` (arrived after a later number); from the stamps: ``bad_stamp`` (outside
    ``[0, 2^31 s)``, dropped), ``implausible_stamp`` and ``clock_jumps``
    (:class:`~iscr_fusion.estimation.clock.StampClock`: the session's clock) and
    ``repeated_stamp`` (the stamp of the previous packet of its kind, dropped).  Live and journal
    replay (:func:`~iscr_fusion.io.journal.read_journal`) decode with this same class and the
    same arrival times and verdicts, so they give the same measurements and counts.
    """

    def __init__(self, robot: Robot) -> None:
        self.names = packet_names(robot)
        self.counts = {"packets": 0, "malformed": 0, "lost": 0, "reordered": 0, "bad_stamp": 0,
                       "repeated_stamp": 0, "not_allowed": 0, "unauthenticated": 0, "forged": 0, "replayed": 0}
        self.senders: dict[str, dict[str, int]] = {}
        self.clock: StampClock[Measurement] = StampClock(lambda m: m.t_ns)
        self._next: int | None = None
        self._stream: int | None = None
        self._latest: dict[str, int] = {}

    def _count_sender(self, sender: Address | None, verdict: str) -> None:
        who = "unknown sender" if sender is None else sender_text(sender)
        if who not in self.senders and len(self.senders) >= MAX_SENDERS:
            who = "other senders"
        per = self.senders.setdefault(who, {})
        per[verdict] = per.get(verdict, 0) + 1

    def decode(self, data: bytes, arrival_ns: int, verdict: int = ACCEPTED,
               sender: Address | None = None) -> list[Measurement]:
        """The measurements passed on after one datagram (none when it is dropped, counted;
        several when it confirms the session's start, see
        :class:`~iscr_fusion.estimation.clock.StampClock`)."""
        c = self.counts
        c["packets"] += 1
        if verdict != ACCEPTED:
            name = VERDICTS[verdict]
            c[name] += 1
            self._count_sender(sender, name)
            return []
        try:
            m, seq = decode_packet_seq(data, self.names)
        except PacketError:
            c["malformed"] += 1
            self._count_sender(sender, "malformed")
            return []
        self._count_sender(sender, "accepted")
        stream = _HEAD2.unpack_from(data)[4] if data[4] == VERSION_HMAC else 0
        if stream != self._stream:
            self._stream, self._next = stream, None
        if self._next is not None:
            gap = (seq - self._next) & 0xFFFFFFFF
            if gap < 1 << 31:
                c["lost"] += gap
                self._next = (seq + 1) & 0xFFFFFFFF
            elif (self._next - 1 - seq) & 0xFFFFFFFF >= REPLAY_WINDOW:  # the sender's numbers started again
                self._next = (seq + 1) & 0xFFFFFFFF
            else:  # an earlier number, counted lost when the gap was seen
                c["reordered"] += 1
                c["lost"] = max(c["lost"] - 1, 0)
        else:
            self._next = (seq + 1) & 0xFFFFFFFF
        if not stamp_ok(m.t_ns):
            c["bad_stamp"] += 1
            return []
        return [m for m in self.clock.offer(m, arrival_ns) if self._fresh(m)]

    def _fresh(self, m: Measurement) -> bool:
        if self._latest.get(m.kind) == m.t_ns:
            self.counts["repeated_stamp"] += 1
            return False
        self._latest[m.kind] = m.t_ns
        return True

    def finish(self) -> None:
        """The end of the session: what the session clock still holds is dropped (counted)."""
        self.clock.finish()

    def faults(self) -> dict[str, int]:
        """The counts (with the session clock's and, by sender, the dropped datagrams' as
        ``sender <addr> <verdict>``), for a :class:`~iscr_fusion.io.bags.Recording`'s ``faults``."""
        out = dict(self.counts) | self.clock.counts
        for who, per in self.senders.items():
            out.update({f"sender {who} {k}": v for k, v in per.items()})
        return out


def recording_packets(robot: Robot, measurements: Iterable[Measurement] | Recording, key: bytes | None = None,
                      stream: int = 0, first_seq: int = 0) -> list[bytes]:
    """The packets a microcontroller would have sent for a recording (missing readings as NaN;
    version 2 with ``key``)."""
    names = packet_names(robot)
    out = []
    msgs = measurements.measurements if isinstance(measurements, Recording) else measurements
    for seq, m in enumerate(msgs, start=first_seq):
        kind = KIND_STRINGS if m.kind == "strings" else KIND_JOINTS
        out.append(encode_packet(kind, seq, m.t_ns, [m.readings.get(n, np.nan) for n in names[kind]], key, stream))
    return out


def send_packets(packets: Iterable[bytes], host: str, port: int, pause_s: float = 2e-4,
                 sock: socket.socket | None = None) -> int:
    """Send packets over UDP (loopback in tests), pausing between them; returns the count.
    ``sock``: send from this socket (its address is the sender's), else from a new one."""
    n = 0
    with socket.socket(_family(host), socket.SOCK_DGRAM) if sock is None else _Borrowed(sock) as s:
        for p in packets:
            s.sendto(p, (host, port))
            n += 1
            if pause_s:
                time.sleep(pause_s)
    return n


class _Borrowed:
    """A socket lent to :func:`send_packets`: not closed after."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock

    def __enter__(self) -> socket.socket:
        return self.sock

    def __exit__(self, *exc: object) -> None:
        return None


def send_at_rate(packets: Iterable[bytes], host: str, port: int, rate_hz: float) -> int:
    """Send packets at ``rate_hz`` on average (paced in bursts of 1 ms); returns the count."""
    n = 0
    t0 = time.perf_counter()
    with socket.socket(_family(host), socket.SOCK_DGRAM) as s:
        for p in packets:
            s.sendto(p, (host, port))
            n += 1
            ahead = n / rate_hz - (time.perf_counter() - t0)
            if ahead > 1e-3:
                time.sleep(ahead)
    return n


def _family(host: str) -> socket.AddressFamily:
    """AF_INET6 for an IPv6 address literal, else AF_INET."""
    try:
        return socket.AF_INET6 if ipaddress.ip_address(host.strip("[]")).version == 6 else socket.AF_INET
    except ValueError:
        return socket.AF_INET


Journal = Callable[[bytes, Address, int, int], None]
"""Journals one datagram: ``(datagram, sender, arrival [ns], verdict)``
(:meth:`~iscr_fusion.io.journal.JournalWriter.append`)."""
_Item = tuple[bytes, Address, int, int]  # (datagram, sender, arrival_ns, verdict)


class _Reader(threading.Thread):
    """Drains the socket into a queue as fast as datagrams arrive (the tracker may lag behind),
    checking each sender (:class:`SenderGate`) and journalling each datagram; stops after
    ``max_packets`` datagrams from allowed senders (every one counts, an empty one too),
    ``idle_timeout`` s without one, or :meth:`stop`.  Datagrams from senders outside ``--allow``
    are counted but neither end the session nor keep it from idling out."""

    def __init__(self, sock: socket.socket, gate: SenderGate, journal: Journal | None,
                 max_packets: int | None, idle_timeout: float | None) -> None:
        super().__init__(name="iscr-udp-reader", daemon=True)
        self.sock = sock
        self.gate = gate
        self.journal = journal
        self.max_packets = max_packets
        self.idle_timeout = idle_timeout
        self.queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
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
                    data, addr = self.sock.recvfrom(65536)
                except TimeoutError:
                    if self.idle_timeout is not None and time.monotonic() - last > self.idle_timeout:
                        break
                    continue
                except OSError:
                    break
                arrival = time.monotonic_ns()
                sender: Address = (str(addr[0]), int(addr[1]))
                verdict = self.gate.check(data, sender)
                if verdict != NOT_ALLOWED:  # others can neither end the session nor keep it from idling out
                    last = arrival * 1e-9
                    self.received += 1
                if self.journal is not None:
                    self.journal(data, sender, arrival, verdict)
                if self.queue.qsize() >= MAX_BACKLOG:
                    self.overflow += 1
                    continue
                self.queue.put((data if verdict == ACCEPTED else b"", sender, arrival, verdict))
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
    """Listen on ``host:port``, check and decode every datagram and hand the valid packets on.

    A reader thread drains the socket into a queue, checking each sender (:class:`SenderGate`:
    ``allow``, ``key``, replays) and journalling every datagram with its sender, arrival time
    and verdict through ``journal``, while this thread decodes the accepted ones
    (:class:`PacketDecoder`), so a burst faster than the tracker is queued, not dropped by the
    kernel.  The receiver only receives and decodes: :meth:`measurements` yields the valid
    packets as they arrive, and :meth:`run` feeds them to an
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
    journal: Journal | None = None
    counts: dict[str, int] = field(default_factory=lambda: {"packets": 0, "malformed": 0})
    keep: bool = True
    allow: Sequence[Network] | None = None
    key: bytes | None = None

    def __post_init__(self) -> None:
        self.sock = socket.socket(_family(self.host), socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            self.sock.bind((self.host.strip("[]"), self.port))
        except (OSError, OverflowError) as exc:
            self.sock.close()
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise IscrFusionError(f"cannot listen on {self.host}:{self.port} ({reason})") from None
        self.port = self.sock.getsockname()[1]
        self.decoder = PacketDecoder(self.robot)
        self.gate = SenderGate(self.decoder.names, self.allow, self.key)
        self.counts = self.decoder.counts
        self.names = self.decoder.names
        where = Path(f"udp://{self.host}:{self.port}")
        self.recording: Recording | LiveCounts = Recording(where) if self.keep else LiveCounts(where)
        self._estimates = 0

    def measurements(self, max_packets: int | None = None, idle_timeout: float | None = None,
                     stop: threading.Event | None = None) -> Iterator[Measurement]:
        """The valid packets as :class:`Measurement` s, as they arrive, until a stop condition
        (see the class docstring); the packet counts end in ``recording.faults``."""
        reader = _Reader(self.sock, self.gate, self.journal, max_packets, idle_timeout)
        reported = (0, 0.0)  # (packets, when)
        reader.start()
        interrupted = False
        try:
            while True:
                if stop is not None and stop.is_set() and not interrupted:
                    interrupted = True
                    reader.stop()
                try:
                    item = reader.queue.get(timeout=POLL_S)
                except queue.Empty:
                    item = ()  # type: ignore[assignment]  # the empty item: nothing arrived in POLL_S
                except KeyboardInterrupt:
                    interrupted = True
                    reader.stop()
                    continue
                if item is None:
                    break
                if item:
                    data, sender, arrival, verdict = item
                    for m in self.decoder.decode(data, arrival, verdict, sender):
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
            self.decoder.finish()
            self.counts["backlog_overflow"] = reader.overflow
            self.recording.faults.update({k: v for k, v in self.decoder.faults().items() if v})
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
        c = self.counts
        dropped = sum(c[k] for k in VERDICTS[1:] if k != "malformed")
        return (f"{c['packets']} packets ({c['malformed']} malformed, {c['lost']} lost"
                f"{f', {dropped} refused senders or replays' if dropped else ''}), {estimates} estimates")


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
    p.add_argument("--key", type=Path, default=None, metavar="FILE",
                   help="sign every packet (version 2, HMAC-SHA256) with this shared key")
    a = p.parse_args(argv)
    try:
        robot = Robot.from_yaml(a.robot)
        host, port = parse_host_port(a.udp)
        key = load_key(a.key) if a.key is not None else None
        packets = recording_packets(robot, read_for_robot(a.bag, robot).measurements, key, new_stream_id())
        n = send_packets(packets, host, port, a.pause)
    except IscrFusionError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    print(f"sent {n} packets to {host}:{port}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
