"""The processes a test run leaves behind (``tests/conftest.py``'s session-finish check).

At the start of the session the pytest process becomes a *child subreaper* (Linux
``prctl(PR_SET_CHILD_SUBREAPER)``): a process whose parent dies is then re-parented to pytest
instead of to init, so a grandchild a test left running (e.g. the ``rerun`` binary behind the
``rerun`` Python launcher whose launcher was killed) is still seen as pytest's child at the end.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from pathlib import Path

PR_SET_CHILD_SUBREAPER = 36
INTERPRETER_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver", "from multiprocessing")
"""Processes Python itself keeps until the interpreter exits (not leaks)."""


def become_subreaper() -> bool:
    """Make this process the subreaper of its descendants (Linux; False elsewhere)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _stat(pid: int) -> tuple[int, str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2:].split()
    return int(rest[1]), rest[0]  # ppid, state


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


def reap() -> None:
    """Collect every exited child (zombies re-parented to this process)."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def live_children(parent: int | None = None) -> list[int]:
    """The running children of ``parent`` (this process), Python's own helper processes left out."""
    parent = os.getpid() if parent is None else parent
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        st = _stat(int(d.name))
        if st is not None and st[0] == parent and st[1] != "Z" and \
                not any(h in cmdline(int(d.name)) for h in INTERPRETER_HELPERS):
            out.append(int(d.name))
    return sorted(out)


def leftovers(grace_s: float = 5.0) -> list[tuple[int, str]]:
    """The children still running after ``grace_s`` seconds (each given the time to end), as (pid, command)."""
    deadline = time.monotonic() + grace_s
    while True:
        reap()
        pids = live_children()
        if not pids or time.monotonic() >= deadline:
            return [(p, cmdline(p)) for p in pids]
        time.sleep(0.2)


def kill_all(pids: list[int]) -> None:
    """SIGKILL each of ``pids`` (the leftovers of this session only), then collect them."""
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    time.sleep(0.2)
    reap()
