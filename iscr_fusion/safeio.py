"""Files and signals without surprises: inputs that never hang, sections that signals cannot cut.

Every text input (robot descriptions, scenarios, ``.msg`` definitions) is read through
:func:`read_text`: it must be a regular file (a FIFO would block forever, a device would
never end), at most :data:`MAX_TEXT_BYTES`, and UTF-8.  :func:`file_kind` names what a path
is for the one-line errors of the pre-flight and of the bag reader.  Text outputs (descriptions,
URDFs) are written with :func:`write_text_atomic`.

:func:`warn` writes the one line of a fault a run survives (``--quiet`` never hides it).
:func:`protected` holds SIGINT and SIGTERM back while outputs are moved into place;
:func:`stop_on_signal` turns them into a stop request for a live session (the first one stops
it, later ones are reported and ignored while what arrived is written).
"""

from __future__ import annotations

import os
import signal
import stat
import sys
import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

MAX_TEXT_BYTES = 4 << 20
"""Largest text input read [bytes] (4 MiB: a robot description or a scenario is a few KiB)."""


def file_kind(mode: int) -> str:
    """``regular file``, ``directory``, ``FIFO``, ``socket``, ``character device``, ... of a stat mode."""
    for test, name in ((stat.S_ISREG, "regular file"), (stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO"),
                       (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device"), (stat.S_ISLNK, "symbolic link")):
        if test(mode):
            return name
    return "special file"


def stat_input(path: str | Path, what: str, error: type[Exception]) -> os.stat_result:
    """``os.stat`` of an input; every failure (missing, symlink loop, no permission) is one ``error``."""
    try:
        return os.stat(path)
    except OSError as exc:
        reason = "no such file or directory" if isinstance(exc, FileNotFoundError) else (exc.strerror or str(exc))
        raise error(f"{path}: cannot read {what} ({reason})") from None
    except ValueError as exc:  # an embedded NUL byte
        raise error(f"{path!r}: not a usable path ({exc})") from None


def read_text(path: str | Path, what: str, error: type[Exception], max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; anything else is one ``error``.

    ``what`` names the input in the message (e.g. ``robot description``); ``error`` is the
    :class:`~iscr_fusion.errors.IscrFusionError` subclass to raise (this helper imports none).
    """
    st = stat_input(path, what, error)
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is a {file_kind(st.st_mode)}, not a {what} file")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise error(f"{path}: larger than {max_bytes >> 20} MiB; not a {what}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{path}: not UTF-8 text (a binary file?); not a {what}") from None


def write_text_atomic(path: str | Path, text: str, error: type[Exception]) -> None:
    """Write ``text`` to a hidden temporary file beside ``path`` and rename it into place: readers
    see the old file or the whole new one, never half; a failure is one ``error`` and leaves no
    temporary file."""
    path = Path(path)
    tmp = path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise error(f"{path}: cannot write ({exc.strerror or exc})") from None


def warn(line: str) -> None:
    """One warning line on stderr, ``iscr-fusion: warning: {line}``: a fault the run survived but
    the user must hear of (never hidden by ``--quiet``, which hides progress and summaries)."""
    try:
        sys.stderr.write(f"iscr-fusion: warning: {line}\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # stderr closed: nothing more can be said
        pass


@contextmanager
def _handling(handler: Callable[[int, FrameType | None], None]) -> Iterator[None]:
    """``handler`` for SIGINT and SIGTERM inside the block, the previous handlers restored after."""
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def protected(note: str | None = None) -> Iterator[list[int]]:
    """Hold SIGINT and SIGTERM back: each one arriving inside is reported with ``note`` (when
    given) and ignored; yields the list of the signals that arrived."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def hold(signum: int, frame: FrameType | None) -> None:
        got.append(signum)
        if note:
            sys.stderr.write(f"iscr-fusion: {signal.Signals(signum).name} ignored: {note}\n")
            sys.stderr.flush()

    with _handling(hold):
        yield got


@contextmanager
def stop_on_signal(first: str, later: str) -> Iterator[threading.Event]:
    """SIGINT and SIGTERM set the yielded event instead of raising: the first one is reported
    with ``first``, every later one with ``later`` and otherwise ignored (main thread only; in
    another thread the event is only set by the caller)."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def request(signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        sys.stderr.write(f"iscr-fusion: {name}: {later if stop.is_set() else first}\n")
        sys.stderr.flush()
        stop.set()

    with _handling(request):
        yield stop
