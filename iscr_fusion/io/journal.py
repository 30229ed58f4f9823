"""The journal of a live session: every datagram as it arrived, so that a crash never loses it.

``track --udp`` appends each received datagram to a journal file (by default ``OUT.journal``
beside ``--out``, else beside ``--rrd``; ``--journal FILE`` names another) with one ``write``
system call per datagram, so everything received is in the operating system's hands at once
(a crash or ``kill -9`` of the process loses nothing; the file is also ``fsync``-ed at most
every :data:`SYNC_EVERY_S` seconds against a power loss).  When the session's outputs are
complete the journal is deleted; when they could not be written (or the process died) it
stays, and ``iscr-fusion track JOURNAL --robot ROBOT.yaml --out BAG`` recovers the session:
the journal is read as a recording (:func:`read_journal`) whose packets are decoded with the
live receiver's own rules, so the EKF gives the estimates the live session gave.

Format: the 8 bytes :data:`MAGIC`, then per datagram a little-endian ``uint32`` length and the
datagram's bytes (``datasets/README.md`` section 7).  A record cut short by a crash ends the
journal; everything before it is read.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

from ..errors import BagError, OutputError
from ..kinematics.robot import Robot
from .checks import JOURNAL_MAGIC
from .reader import CustomStrings, Recording, read_for_robot

MAGIC = JOURNAL_MAGIC
"""First bytes of a journal."""
SYNC_EVERY_S = 1.0
"""Longest time between two ``fsync`` of a journal [s]."""
MAX_DATAGRAM = 65536
"""A journal record longer than this is damage: the journal ends there."""
_LEN = struct.Struct("<I")


class JournalWriter:
    """Append-only journal of one live session (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.records = 0
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
            os.write(self._fd, MAGIC)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot create the journal ({exc.strerror or exc})") from None
        self._synced = time.monotonic()
        self.error: OSError | None = None

    def append(self, datagram: bytes) -> None:
        """Journal one datagram (a write error is kept in :attr:`error`; the session goes on)."""
        if self._fd < 0 or self.error is not None:
            return
        try:
            os.write(self._fd, _LEN.pack(len(datagram)) + datagram)
            self.records += 1
            now = time.monotonic()
            if now - self._synced >= SYNC_EVERY_S:
                os.fsync(self._fd)
                self._synced = now
        except OSError as exc:
            self.error = exc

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
    """Whether ``path`` is a regular file starting with :data:`MAGIC`."""
    try:
        if not path.is_file():
            return False
        with open(path, "rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def read_journal(path: Path, robot: Robot) -> Recording:
    """A journal as a :class:`Recording`: its datagrams decoded in arrival order with the live
    receiver's rules (:class:`~iscr_fusion.io.udp.PacketDecoder`); ``faults`` holds its counts.

    A message stamped before the latest one (the live EKF refused it) is left out and counted
    ``older``, so the messages are in time order for every estimator and the EKF gives the
    live session's estimates."""
    from .udp import PacketDecoder  # the live receiver's rules: imported when a journal is read
    dec = PacketDecoder(robot)
    rec = Recording(path)
    latest = -1
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise BagError(f"{path}: not a journal of a live session")
            while True:
                head = f.read(_LEN.size)
                if len(head) < _LEN.size:
                    break
                (n,) = _LEN.unpack(head)
                data = f.read(n) if n <= MAX_DATAGRAM else b""
                if len(data) < n or n > MAX_DATAGRAM:
                    rec.faults["journal_cut"] = 1
                    break
                m = dec.decode(data)
                if m is None:
                    continue
                if m.t_ns < latest:
                    rec.faults["older"] = rec.faults.get("older", 0) + 1
                    continue
                latest = m.t_ns
                rec.measurements.append(m)
    except OSError as exc:
        raise BagError(f"{path}: cannot read the journal ({exc.strerror or exc})") from None
    rec.faults.update(dec.faults())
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
