"""Helpers shared by the benchmarks: timing, child processes with their peak memory, result rows.

Every benchmark script prints its table when run alone and, with ``--json``, one JSON list of
rows (``benchmarks/run_all.py`` runs them for this tree, and for a baseline tree with
``--baseline REF``, and prints one table).  A row: ``key``, ``group``, ``what``, ``value``,
``unit``, ``aim`` (text such as ``"< 100"`` or ``">= 5000"``, or None) and ``note``.
"""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any


def median_us(fn: Callable[[], object], repeat: int = 31, number: int = 200) -> float:
    """Median over ``repeat`` batches of the mean time of ``number`` calls, in microseconds."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number * 1e6)
    samples.sort()
    return samples[len(samples) // 2]


def best_us(fn: Callable[[], object], repeat: int = 15, number: int = 200) -> float:
    """Best over ``repeat`` batches of the mean time of ``number`` calls [us] (the machine is shared:
    the best batch is the least disturbed one)."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number * 1e6)
    return best


def row(key: str, group: str, what: str, value: float | None, unit: str, aim: str | None = None,
        note: str = "") -> dict[str, Any]:
    """One result row (see the module docstring)."""
    return {"key": key, "group": group, "what": what, "value": value, "unit": unit, "aim": aim, "note": note}


def run_measured(cmd: list[str], env: dict[str, str] | None = None, cwd: str | None = None,
                 timeout: float = 3600.0) -> tuple[float, float, str, str]:
    """Run ``cmd``; return (wall [s], the child's peak resident memory [MB] by ``os.wait4``, stdout,
    stderr).  Raises ``RuntimeError`` when it fails."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, **(env or {})},
                         cwd=cwd)
    out_b, err_b = b"", b""
    sel = selectors.DefaultSelector()
    assert p.stdout is not None and p.stderr is not None
    sel.register(p.stdout, selectors.EVENT_READ)
    sel.register(p.stderr, selectors.EVENT_READ)
    deadline = t0 + timeout
    open_streams = 2
    while open_streams:
        for key, _ in sel.select(timeout=max(0.0, deadline - time.perf_counter())):
            chunk = os.read(key.fileobj.fileno(), 65536)  # type: ignore[union-attr]
            if not chunk:
                sel.unregister(key.fileobj)
                open_streams -= 1
            elif key.fileobj is p.stdout:
                out_b += chunk
            else:
                err_b += chunk
        if time.perf_counter() > deadline:
            p.kill()
            raise subprocess.TimeoutExpired(cmd, timeout)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    out, err = out_b.decode(errors="replace"), err_b.decode(errors="replace")
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {err.strip()[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0, out, err


def emit(rows: list[dict[str, Any]], title: str) -> None:
    """Print the rows as JSON (``--json``) or as this benchmark's own table."""
    if "--json" in sys.argv:
        print(json.dumps(rows))
        return
    print(title)
    for r in rows:
        v = "-" if r["value"] is None else f"{r['value']:.4g}"
        print(f"  {r['what']:70s} {v:>10s} {r['unit']:8s} {r['aim'] or '':>10s}  {r['note']}")
