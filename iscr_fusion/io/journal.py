"""The journal of a live session: every datagram as it arrived, so that a crash never loses it.

``track --udp`` appends each received datagram to a journal file (by default ``OUT.journal``
beside ``--out``, else beside ``--rrd``; ``--journal FILE`` names another) with one ``write``
system call per datagram, so everything received is in the operating system's hands at once
(a crash or ``kill -9`` of the process loses nothing; the file is also ``fsync``-ed at most
every :data:`SYNC_EVERY_S` seconds against a power loss).  When the session's outputs are
complete the journal is deleted; when they could not be written (or the process died) it
stays, and ``iscr-fusion track JOURNAL --robot ROBOT.yaml --out BAG`` recovers the session:
the journal is read as a recording (:func:`read_journal`) whose packets are decoded with the
live receiver's own rules, verdicts and arrival times, so the EKF gives the estimates, and the
summary the counts, the live session gave.

**A write error** (a full disk, an I/O error, a short write) is reported at once, one line on
stderr; the journal stops there (the record being written may be cut) and *the session goes
on without it*: its outputs are written at the end as usual, the summary says that the journal
failed and after how many records, and the exit status is 1 (:data:`JOURNAL_FAILED_EXIT`).

Format 2 (:data:`MAGIC`, written): the 8 bytes ``ISCRJNL2``, then one record per datagram::

    offset  size  type      field
    0       4     char[4]   record marker "JREC"
    4       4     uint32    n, bytes of the datagram kept (0 for a dropped one)
    8       8     int64     arrival [ns] (the receiver's monotonic clock)
    16      1     uint8     verdict (iscr_fusion.io.udp.VERDICTS; 0 = accepted)
    17      16    bytes     sender address (IPv6; IPv4 as ::ffff:a.b.c.d)
    33      2     uint16    sender port
    35      n     bytes     the datagram (accepted ones only)
    35+n    4     uint32    CRC-32 of bytes [4, 35 + n) of the record

**Recovery resynchronises**: a record whose marker, length or CRC is wrong is damage; the
reader scans forward to the next record marker that starts a record with a valid CRC and goes
on from there, counting ``journal_damaged`` (damaged places), ``journal_skipped_records``
(record markers inside the skipped bytes, at least one per place) and
``journal_skipped_bytes``.  A record cut short at the end (a crash) is ``journal_cut``.
Format 1 (``ISCRJNL1``, written by earlier versions: per datagram a uint32 length and the
bytes, no sender, verdict or arrival time) is still read: every datagram as accepted, arrival
times unknown (taken as zero), and it ends at its first damaged record.
"""

from __future__ import annotations

import ipaddress
import mmap
import os
import struct
import sys
import time
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

from ..errors import BagError, OutputError
from ..kinematics.robot import Robot
from .reader import CustomStrings, Recording, read_for_robot

MAGIC = b"ISCRJNL2"
"""First bytes of a journal (format 2)."""
MAGIC_V1 = b"ISCRJNL1"
"""First bytes of a format-1 journal (still read)."""
RECORD_MARKER = b"JREC"
"""First bytes of every record (format 2)."""
SYNC_EVERY_S = 1.0
"""Longest time between two ``fsync`` of a journal [s]."""
MAX_DATAGRAM = 65536
"""A journal record longer than this is damage."""
JOURNAL_FAILED_EXIT = 1
"""Exit status of a live session whose outputs are complete but whose journal failed."""
_LEN = struct.Struct("<I")
_RECORD = struct.Struct("<4sIqB16sH")
_CRC = struct.Struct("<I")


def _address(host: str) -> bytes:
    try:
        ip = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return bytes(16)
    if isinstance(ip, ipaddress.IPv4Address):
        ip = ipaddress.IPv6Address(b"\0" * 10 + b"\xff\xff" + ip.packed)
    return ip.packed


def _host(packed: bytes) -> str:
    ip = ipaddress.IPv6Address(packed)
    return str(ip.ipv4_mapped) if ip.ipv4_mapped is not None else str(ip)


def encode_record(datagram: bytes, sender: tuple[str, int], arrival_ns: int, verdict: int) -> bytes:
    """One format-2 record (module docstring); the datagram is kept only when ``verdict`` is 0."""
    kept = datagram if verdict == 0 else b""
    body = _RECORD.pack(RECORD_MARKER, len(kept), int(arrival_ns), verdict, _address(sender[0]),
                        sender[1] & 0xFFFF) + kept
    return body + _CRC.pack(zlib.crc32(body[4:]) & 0xFFFFFFFF)


def say_error(line: str) -> None:
    """One error line on stderr, at once."""
    sys.stderr.write(f"iscr-fusion track: error: {line}\n")
    sys.stderr.flush()


class JournalWriter:
    """Append-only journal of one live session (see the module docstring).

    ``on_error`` receives the one line of a write error (default: stderr at once); after it the
    journal writes nothing more and :attr:`error` holds the error.
    """

    def __init__(self, path: Path, on_error: Callable[[str], None] = say_error) -> None:
        self.path = Path(path)
        self.records = 0
        self.on_error = on_error
        self.error: OSError | None = None
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot create the journal ({exc.strerror or exc})") from None
        try:
            self._write(MAGIC)
        except OSError as exc:
            os.close(self._fd)
            self.path.unlink(missing_ok=True)
            raise OutputError(f"{self.path}: cannot write the journal ({exc.strerror or exc})") from None
        self._synced = time.monotonic()

    def _write(self, data: bytes) -> None:
        n = os.write(self._fd, data)
        if n != len(data):  # a short write: the disk is full
            import errno
            raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)}: {n} of {len(data)} bytes written")

    @property
    def failed(self) -> bool:
        """Whether a write failed (the journal stopped there)."""
        return self.error is not None

    def append(self, datagram: bytes, sender: tuple[str, int] = ("::", 0), arrival_ns: int = 0,
               verdict: int = 0) -> None:
        """Journal one datagram (a write error is reported at once through ``on_error`` and the
        journal stops; the session goes on)."""
        if self._fd < 0 or self.error is not None:
            return
        try:
            self._write(encode_record(datagram, sender, arrival_ns, verdict))
            self.records += 1
            now = time.monotonic()
            if now - self._synced >= SYNC_EVERY_S:
                os.fsync(self._fd)
                self._synced = now
        except OSError as exc:
            self.error = exc
            self.on_error(f"journal {self.path}: cannot write ({exc.strerror or exc}) after {self.records} "
                          "records; the session goes on without a journal")

    def summary(self) -> str | None:
        """The summary line of a failed journal, or None."""
        if self.error is None:
            return None
        return (f"  journal: FAILED after {self.records} records ({self.error.strerror or self.error}); "
                f"the session went on without it (exit status {JOURNAL_FAILED_EXIT})")

    def close(self, keep: bool) -> None:
        """Close; delete the journal unless ``keep``."""
        if self._fd < 0:
            return
        try:
            os.fsync(self._fd)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = -1
        if not keep:
            self.path.unlink(missing_ok=True)


def is_journal(path: Path) -> bool:
    """Whether ``path`` is a regular file starting with :data:`MAGIC` or :data:`MAGIC_V1`."""
    try:
        if not path.is_file():
            return False
        with open(path, "rb") as f:
            return f.read(len(MAGIC)) in (MAGIC, MAGIC_V1)
    except OSError:
        return False


Record = tuple[bytes, tuple[str, int] | None, int, int]
"""(datagram, sender, arrival [ns], verdict) of one journal record."""


def _valid_at(buf: bytes | mmap.mmap, i: int) -> int:
    """The length of a valid record at ``buf[i:]``; 0 when the record there is damaged; -1 when
    it is the start of a record cut by the end of ``buf``."""
    rest = len(buf) - i
    if rest < len(RECORD_MARKER):
        return -1 if RECORD_MARKER.startswith(buf[i:]) else 0
    if buf[i:i + 4] != RECORD_MARKER:
        return 0
    if rest < _RECORD.size:
        return -1
    (n,) = _LEN.unpack_from(buf, i + 4)
    if n > MAX_DATAGRAM:
        return 0
    end = i + _RECORD.size + n + _CRC.size
    if end > len(buf):
        return -1
    (crc,) = _CRC.unpack_from(buf, end - _CRC.size)
    return end - i if zlib.crc32(buf[i + 4:end - _CRC.size]) & 0xFFFFFFFF == crc else 0


def journal_records(path: Path, faults: dict[str, int]) -> Iterator[Record]:
    """The records of a journal in order, resynchronising after damage (module docstring); the
    damage is counted into ``faults``.  ``BagError`` when it is no journal or cannot be read."""
    try:
        with open(path, "rb") as f:
            magic = f.read(len(MAGIC))
            if magic == MAGIC_V1:
                yield from _records_v1(f, faults)
                return
            if magic != MAGIC:
                raise BagError(f"{path}: not a journal of a live session")
            if os.fstat(f.fileno()).st_size == len(MAGIC):
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                yield from _records(buf, faults)
    except OSError as exc:
        raise BagError(f"{path}: cannot read the journal ({exc.strerror or exc})") from None


def _records(buf: mmap.mmap, faults: dict[str, int]) -> Iterator[Record]:
    i, end = len(MAGIC), len(buf)
    while i < end:
        size = _valid_at(buf, i)
        if size > 0:
            _, n, arrival, verdict, addr, port = _RECORD.unpack_from(buf, i)
            start = i + _RECORD.size
            yield bytes(buf[start:start + n]), (_host(addr), port), arrival, verdict
            i += size
            continue
        j, records = i, 1  # damage at i: scan for the next record marker that starts a valid record
        while True:
            j = buf.find(RECORD_MARKER, j + 1)
            if j < 0:
                j = end
                break
            if _valid_at(buf, j) > 0:
                break
            records += 1
        if size < 0 and j == end:  # a record cut by the end (a crash while writing it), nothing valid after
            faults["journal_cut"] = 1
            return
        faults["journal_damaged"] = faults.get("journal_damaged", 0) + 1
        faults["journal_skipped_records"] = faults.get("journal_skipped_records", 0) + records
        faults["journal_skipped_bytes"] = faults.get("journal_skipped_bytes", 0) + j - i
        i = j


def _records_v1(f: object, faults: dict[str, int]) -> Iterator[Record]:
    read = f.read  # type: ignore[attr-defined]  # a binary file object (typed object for the v1 reader)
    while True:
        head = read(_LEN.size)
        if len(head) < _LEN.size:
            return
        (n,) = _LEN.unpack(head)
        data = read(n) if n <= MAX_DATAGRAM else b""
        if len(data) < n or n > MAX_DATAGRAM:
            faults["journal_cut"] = 1
            return
        yield data, None, 0, 0


def read_journal(path: Path, robot: Robot) -> Recording:
    """A journal as a :class:`Recording`: its datagrams decoded in arrival order with the live
    receiver's rules (:class:`~iscr_fusion.io.udp.PacketDecoder`), with the verdicts, senders and
    arrival times the live session gave them; ``faults`` holds its counts (the live session's)
    and the journal's damage.

    A message stamped before the latest one (the live EKF refused it) is left out and counted
    ``older``, so the messages are in time order for every estimator and the EKF gives the
    live session's estimates."""
    from .udp import PacketDecoder  # the live receiver's rules: imported when a journal is read
    dec = PacketDecoder(robot)
    rec = Recording(path)
    latest = -1
    damage: dict[str, int] = {}
    for data, sender, arrival, verdict in journal_records(path, damage):
        for m in dec.decode(data, arrival, verdict, sender):
            if m.t_ns < latest:
                rec.faults["older"] = rec.faults.get("older", 0) + 1
                continue
            latest = m.t_ns
            rec.measurements.append(m)
    dec.finish()
    rec.faults.update({k: v for k, v in dec.faults().items() if v})
    rec.faults.update(damage)
    rec.topics = {robot.topics["strings"]: "udp", robot.topics["joints"]: "udp"}
    return rec


def read_bag_or_journal(path: Path, robot: Robot, start_s: float | None = None, end_s: float | None = None,
                        custom: CustomStrings | None = None, truth: bool = True) -> Recording:
    """:func:`~iscr_fusion.io.reader.read_for_robot` (``truth``: read the truth topics), or
    :func:`read_journal` for a journal (whole)."""
    if is_journal(path):
        if start_s is not None or end_s is not None or custom is not None:
            raise BagError(f"{path}: a journal is replayed whole (no --start/--end/--strings-msg)")
        return read_journal(path, robot)
    return read_for_robot(path, robot, start_s, end_s, custom, truth=truth)
