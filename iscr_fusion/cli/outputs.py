"""All-or-nothing outputs: every output of a run is staged and moved into place only when all are complete.

:class:`OutputSet` (made by :func:`~iscr_fusion.cli.preflight.preflight`) gives each output a
staged path inside a hidden staging folder beside it (``.iscr-staging-<pid>-<n>`` in the
output's folder, so the final move is a rename on one file system).  Writers write the staged
path; :meth:`OutputSet.commit` then checks that every output was written and renames them all
into place (an existing output with ``--force`` is first moved aside and deleted only after the
new set is in place; a failure rolls the renames back).  Until then nothing is visible, and
:meth:`OutputSet.discard` (on any error, Ctrl-C or SIGTERM) deletes the staging folders.

Signals: :func:`install_signal_handlers` turns SIGTERM into :class:`Terminated` (a
``KeyboardInterrupt``, so it unwinds like Ctrl-C and every staging folder is discarded), ignores
every SIGINT or SIGTERM after the first (the run is already ending), and ignores SIGXFSZ (a
file-size limit is then an error line, not a crash).
:func:`~iscr_fusion.safeio.protected` holds SIGINT and SIGTERM back while outputs are moved into
place or discarded: each one is reported and ignored.  Staging folders left by a process that
was killed with SIGKILL are removed by the next run that writes in the same folder
(:func:`remove_stale_staging`).
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import signal
import socket
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType

from ..errors import OutputError
from ..safeio import protected

STAGING = ".iscr-staging-"
"""Prefix of a staging folder (then ``<pid>-<n>-<host>``)."""
HOST = re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname())[:64] or "host"
"""This machine's name in staging folder names: a process id is only checked on its own machine
(the workers of a cluster write into one shared staging folder from several machines)."""
ASIDE = ".iscr-aside-"
"""Infix of an existing output moved aside during a commit (``.<name>.iscr-aside-<pid>``)."""
_COUNTER = itertools.count()
_OPEN: set[OutputSet] = set()
_COMMITTED: list[Path] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM was received (raised by the handler of :func:`install_signal_handlers`)."""


def _ignore_later(signum: int, frame: FrameType | None) -> None:
    """A SIGINT or SIGTERM after the first: the run is already unwinding to its one line."""


def _first_signal(signum: int, frame: FrameType | None) -> None:
    """The first SIGINT or SIGTERM of a run unwinds it (``KeyboardInterrupt`` or
    :class:`Terminated`); every later one is ignored, so that none can interrupt the unwinding,
    the discarding of its staged outputs or its one line."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _ignore_later)
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def install_signal_handlers() -> None:
    """SIGINT raises ``KeyboardInterrupt`` and SIGTERM :class:`Terminated`, the first one only
    (see :func:`_first_signal`; a SIGINT ignored by the parent stays ignored); SIGXFSZ is ignored
    (writes past a file-size limit fail with ``EFBIG`` instead of killing the process).  Only in
    the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _first_signal)
    signal.signal(signal.SIGTERM, _first_signal)
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def _pid_of(tail: str) -> int | None:
    head = tail.split("-", 1)[0]
    return int(head) if head.isdigit() else None


def _here(tail: str) -> bool:
    """Whether a staging folder's ``<pid>-<n>[-<host>]`` was made on this machine (no host: an
    older name, made here)."""
    parts = tail.split("-", 2)
    return len(parts) < 3 or parts[2] == HOST


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def remove_stale_staging(path: Path) -> None:
    """Beside ``path``: delete staging folders of processes that no longer run, and put back an
    output that such a process had moved aside (when nothing replaced it), else delete it."""
    folder = path.parent
    try:
        entries = [e.name for e in os.scandir(folder) if e.name.startswith(".")]
    except OSError:
        return
    for name in entries:
        if name.startswith(STAGING):
            pid = _pid_of(name[len(STAGING):])
            if pid is not None and pid != os.getpid() and _here(name[len(STAGING):]) and not _alive(pid):
                _remove(folder / name)
        elif ASIDE in name:
            original, _, tail = name[1:].rpartition(ASIDE)
            pid = _pid_of(tail)
            if pid is None or pid == os.getpid() or _alive(pid):
                continue
            target = folder / original
            if original and not os.path.lexists(target):
                os.rename(folder / name, target)
            else:
                _remove(folder / name)


class OutputSet:
    """The outputs of one run, staged until :meth:`commit` (see the module docstring).

    Parameters
    ----------
    paths : final paths of the outputs (distinct; their folders exist).
    flags : the flag naming each output, for messages.
    recheck : called at commit time with an output that exists by then (``OutputError`` when it
        may not be replaced); by default every existing output is refused.
    """

    def __init__(self, paths: Sequence[Path], flags: Sequence[str] | None = None,
                 recheck: Callable[[Path], None] | None = None) -> None:
        self.paths = [Path(p) for p in paths]
        self.flags = dict(zip(self.paths, flags or ["output"] * len(self.paths)))
        self.recheck = recheck
        self.committed = False
        self._staging: dict[Path, Path] = {}
        tag = f"{STAGING}{os.getpid()}-{next(_COUNTER)}-{HOST}"
        try:
            for p in self.paths:
                folder = p.parent
                if folder not in self._staging:
                    d = folder / tag
                    d.mkdir()
                    self._staging[folder] = d
        except OSError as exc:
            self.discard()
            raise OutputError(f"{exc.filename and Path(exc.filename).parent}: cannot write there "
                              f"({exc.strerror or exc})") from None
        _OPEN.add(self)

    def path(self, final: Path | None) -> Path | None:
        """Where to write the output ``final`` (None stays None)."""
        if final is None:
            return None
        final = Path(final)
        if final not in self.flags:
            raise ValueError(f"{final} is not an output of this run")
        return self._staging[final.parent] / final.name

    def staged(self, final: Path) -> Path:
        """:meth:`path` of an output that is given."""
        p = self.path(final)
        assert p is not None
        return p

    def keep(self, paths: Sequence[Path]) -> None:
        """Only ``paths`` (outputs of this set) are committed; the others' staged files are dropped
        with the staging folder (the outputs of the failed tasks of a run)."""
        wanted = {Path(p) for p in paths}
        if not wanted <= set(self.paths):
            raise ValueError("keep() names outputs that are not in this set")
        self.paths = [p for p in self.paths if p in wanted]

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self.committed:
            self.discard()

    def commit(self, note: str | None = "the outputs are being moved into place") -> None:
        """Move every staged output into place, all or none (``OutputError`` when one is missing
        or cannot be placed; nothing is then changed)."""
        with protected(note):
            for p in self.paths:
                if not os.path.lexists(self.staged(p)):
                    self.discard()
                    raise OutputError(f"{p}: {self.flags[p]} was not written; nothing written")
            aside: list[tuple[Path, Path]] = []
            placed: list[Path] = []
            try:
                for p in self.paths:
                    if os.path.lexists(p):
                        if self.recheck is None:
                            raise OutputError(f"{p}: appeared while the command ran; not replaced")
                        try:
                            self.recheck(p)
                        except OutputError as exc:
                            raise OutputError(f"{p}: appeared while the command ran and may not be replaced "
                                              f"({str(exc).removeprefix(f'{p}: ')})") from None
                        a = p.parent / f".{p.name}{ASIDE}{os.getpid()}"
                        _remove(a)
                        os.rename(p, a)
                        aside.append((p, a))
                    os.rename(self.staged(p), p)
                    placed.append(p)
            except (OSError, OutputError) as exc:
                for p in reversed(placed):
                    os.rename(p, self.staged(p))
                for p, a in reversed(aside):
                    os.rename(a, p)
                self.discard()
                if isinstance(exc, OutputError):
                    raise OutputError(f"{exc}; nothing written") from None
                raise OutputError(f"{exc.filename or 'output'}: cannot move into place ({exc.strerror or exc}); "
                                  "nothing written") from None
            for _, a in aside:
                _remove(a)
            self.committed = True
            _COMMITTED.extend(self.paths)
            self._cleanup()

    def discard(self) -> None:
        """Delete every staged output (nothing of the run becomes visible)."""
        with protected():
            self._cleanup()

    def _cleanup(self) -> None:
        for d in self._staging.values():
            _remove(d)
        self._staging = {k: v for k, v in self._staging.items() if os.path.lexists(v)}
        _OPEN.discard(self)


def committed_since(mark: list[Path] | None = None) -> list[Path]:
    """Outputs committed in this process (all, or those after an earlier call's result ``mark``)."""
    return list(_COMMITTED) if mark is None else _COMMITTED[len(mark):]


def discard_open() -> None:
    """Discard every output set of this process that was neither committed nor discarded."""
    for s in list(_OPEN):
        s.discard()


@contextmanager
def writing() -> Iterator[None]:
    """An ``OSError`` while outputs are written (a full disk, a file-size limit, a folder that
    vanished) becomes one :class:`~iscr_fusion.errors.OutputError`; the caller's
    :class:`OutputSet` then discards everything."""
    try:
        yield
    except OSError as exc:
        raise OutputError(f"cannot write the outputs ({exc.strerror or exc}); nothing written") from None
