"""Dask as the execution engine: 1 against 2 workers, and its cost per task against a process pool.

``python benchmarks/bench_dask.py [--recordings N] [--seconds S] [--trivial N]``

Measured side by side in one run on this machine:

* ``smooth`` of N simulated recordings (the batch command's task, :func:`iscr_fusion.cli.batch.work`)
  on a local Dask cluster of 1 worker and of 2 workers, cluster start-up included (what a user
  waits for): wall of each and the ratio;
* the cost per task of the engine itself: N trivial tasks (they return at once) on a local Dask
  cluster of 2 workers against ``concurrent.futures.ProcessPoolExecutor(2)`` with ``spawn`` (the
  engine before Dask), start-up and shut-down of each included, and with start-up excluded
  (tasks submitted to an engine already running).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from iscr_fusion.cli import main  # noqa: E402
from iscr_fusion.cli.batch import work  # noqa: E402
from iscr_fusion.parallel import Engine, Pool, run_tasks  # noqa: E402

ROBOT = str(ROOT / "datasets" / "robots" / "iscr.yaml")


def nothing(i: int) -> int:
    """A trivial task."""
    return i


def smooth_tasks(root: Path, n: int, seconds: float) -> list[tuple[object, ...]]:
    """The batch command's tasks: smooth each of ``n`` simulated recordings into ``root/out``."""
    import argparse as ap

    from iscr_fusion.cli.parser import build_parser
    for i in range(n):
        assert main(["simulate", "--robot", ROBOT, "--out", str(root / f"r{i}"), "--duration", f"{seconds:g}",
                     "--seed", str(i), "--quiet"]) == 0
    ns: ap.Namespace = build_parser().parse_args(["smooth", str(root / "r0"), "--robot", ROBOT, "--quiet"])
    d = {k: v for k, v in vars(ns).items() if k != "func"}
    (root / "out").mkdir()
    return [("smooth", d, str(root / f"r{i}"), str(root / "out" / f"r{i}")) for i in range(n)]


def timed(f: object, *a: object) -> float:
    t0 = time.perf_counter()
    f(*a)  # type: ignore[operator]
    return time.perf_counter() - t0


def clear(root: Path) -> None:
    import shutil
    shutil.rmtree(root / "out")
    (root / "out").mkdir()


def main_() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recordings", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--trivial", type=int, default=200)
    a = ap.parse_args()
    rows: list[tuple[str, float, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tasks = smooth_tasks(root, a.recordings, a.seconds)
        w1 = timed(run_tasks, work, tasks, Engine(jobs=1))
        clear(root)
        wl1 = timed(run_tasks, work, tasks, Engine(jobs=2))
        clear(root)
        rows.append((f"smooth {a.recordings} recordings of {a.seconds:g} s, in-process (--jobs 1)", w1, "s"))
        rows.append(("  the same on a local Dask cluster of 2 workers (--jobs 2)", wl1, "s"))
        rows.append(("  ratio --jobs 1 / --jobs 2", w1 / wl1, "x"))
        ctx = get_context("spawn")

        def pool_run(n: int) -> None:
            with ProcessPoolExecutor(2, mp_context=ctx) as pool:
                list(pool.map(nothing, range(n)))

        trivial = [(i,) for i in range(a.trivial)]
        d_all = timed(run_tasks, nothing, trivial, Engine(jobs=2))
        p_all = timed(pool_run, a.trivial)
        with Pool(Engine(jobs=2)) as pool:
            pool.run(nothing, trivial[:2])
            d_run = timed(pool.run, nothing, trivial)
        with ProcessPoolExecutor(2, mp_context=ctx) as ppool:
            list(ppool.map(nothing, range(2)))
            t0 = time.perf_counter()
            list(ppool.map(nothing, range(a.trivial)))
            p_run = time.perf_counter() - t0
        rows.append((f"{a.trivial} trivial tasks, 2 workers, start-up included: Dask local cluster", d_all, "s"))
        rows.append(("  the same on a ProcessPoolExecutor (spawn)", p_all, "s"))
        rows.append(("  ratio Dask / process pool", d_all / p_all, "x"))
        rows.append(("cost per task on a running engine: Dask", 1e3 * d_run / a.trivial, "ms"))
        rows.append(("  the same on a running ProcessPoolExecutor", 1e3 * p_run / a.trivial, "ms"))
        rows.append(("  ratio Dask / process pool", d_run / p_run, "x"))
    print(f"bench_dask on {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"{name.ljust(width)}  {value:10.3f} {unit}")


if __name__ == "__main__":
    main_()
