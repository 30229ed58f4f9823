"""Many recordings at once: ``iscr-fusion track|smooth|static|evaluate BAG1 BAG2 ... --jobs N``.

Each recording is one job: the command's own single-recording run (``run_one``) on that input,
writing ``--out-dir D/<input name>`` atomically, in a separate process when ``--jobs N > 1``
(processes started with ``spawn``: nothing is shared between jobs; each process's BLAS and
OpenMP pools get one thread unless the environment says otherwise, as N processes already use N
cores and more threads only contend for them).  A recording that fails
is reported in the table with its one-line error and the others go on; the exit status is 2
if any failed.  The table has one row per recording, in the order given.  One recording
without ``--out-dir`` is the single-recording command exactly as before (its own summary).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..errors import IscrFusionError
from .options import OutputOptions, Storage
from .preflight import Input

FAILED = "failed"
WORKER_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Thread-count variables set to 1 for the worker processes of ``--jobs N > 1`` (when unset)."""


@contextmanager
def single_threaded_workers() -> Iterator[None]:
    """Within the block, processes started inherit ``WORKER_THREAD_VARIABLES`` = 1 (those the
    user has not set); this process's environment is restored afterwards."""
    added = [k for k in WORKER_THREAD_VARIABLES if k not in os.environ]
    os.environ.update({k: "1" for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def add_arguments(p: argparse.ArgumentParser, outputs: bool = True) -> None:
    """``--out-dir`` (when the command writes bags) and ``--jobs``."""
    if outputs:
        p.add_argument("--out-dir", type=Path, default=None, metavar="DIR",
                       help="with several inputs: write each output as DIR/<input name> (created if missing)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="with several inputs: run N of them at a time in parallel processes (default 1)")


def output_path(out_dir: Path, bag: Path, storage: str) -> Path:
    """``out_dir/<input name>``: a ``.bag`` file for ROS 1 storage, else a ROS 2 folder."""
    stem = bag.name[:-4] if bag.name.endswith(".bag") else bag.name
    return out_dir / (f"{stem}.bag" if storage == "ros1" else stem)


@dataclass(frozen=True)
class BatchOptions:
    """How a command runs its inputs: the input ``bags``; ``writes`` (the command has
    ``--out-dir``) with ``out_dir``, the single ``out`` given (``--out``), its ``storage``;
    ``jobs`` in parallel; ``viewer`` (a rerun output asked for); ``quiet``; and the ``shared``
    inputs every input's run reads (checked once, before any job)."""

    bags: tuple[Path, ...]
    writes: bool
    out_dir: Path | None
    out: Path | None
    storage: Storage
    jobs: int
    viewer: bool
    quiet: bool
    shared: tuple[Input, ...] = ()

    @classmethod
    def from_args(cls, args: argparse.Namespace, shared: Sequence[Input] = (),
                  bags: Sequence[Path] | None = None) -> BatchOptions:
        """From the parsed arguments: ``bags`` (default ``args.bags``) and the ``shared`` inputs."""
        given = vars(args)
        out = OutputOptions.from_args(args)
        return cls(tuple(Path(b) for b in (args.bags if bags is None else bags)), "out_dir" in given,
                   given.get("out_dir"), out.out, out.storage, int(args.jobs), out.viewer, out.quiet, tuple(shared))

    def check(self) -> list[Path | None]:
        """Everything that refuses the whole command at once (one error line, not one failed row
        per input): ``--out`` with several inputs, a viewer, no ``--out-dir``, ``--jobs < 1``,
        the shared inputs, an ``--out-dir`` that is or lies inside an input, colliding output
        names.  Returns each input's output (None without ``--out-dir``); creates ``--out-dir``."""
        from .preflight import preflight
        if self.out is not None:
            raise IscrFusionError("with several inputs give --out-dir DIR, not --out")
        if self.viewer:
            raise IscrFusionError("--rrd, --spawn and --connect take one input at a time")
        if self.writes and self.out_dir is None:
            raise IscrFusionError("several inputs need --out-dir DIR for their outputs")
        if self.jobs < 1:
            raise IscrFusionError(f"--jobs must be at least 1, got {self.jobs}")
        preflight(self.shared, [])
        out_dir = self.out_dir
        if out_dir is None:
            return [None] * len(self.bags)
        where = out_dir.resolve()
        for b in self.bags:
            bw = b.resolve()
            if where == bw or bw in where.parents:
                raise IscrFusionError(f"{out_dir}: --out-dir would write into the input {b}")
        outs = [output_path(out_dir, b, self.storage) for b in self.bags]
        if len(set(outs)) != len(outs):
            raise IscrFusionError("two inputs have the same name: their outputs in --out-dir would collide")
        if out_dir.exists() and not out_dir.is_dir():
            raise IscrFusionError(f"{out_dir}: not a directory")
        out_dir.mkdir(parents=True, exist_ok=True)
        return list(outs)


O = TypeVar("O")
R = TypeVar("R")


def run_batch(command: str, batch: BatchOptions, for_input: Callable[[Path, Path | None, bool], O],
              run_one: Callable[[O], R], print_one: Callable[[O, R], None], as_json: bool = False) -> int:
    """Run ``command`` on every input of ``batch``; see the module docstring.

    ``for_input(bag, out, one)`` gives the command's options of one input (``one``: the only
    input, run exactly as the single-recording command); ``run_one`` runs them (in this process
    for one input, else in ``iscr_fusion.cli.commands.<command>.run_one`` of each job);
    ``print_one`` prints a single input's report; ``as_json`` prints the rows of several inputs
    as JSON (their ``json`` field parsed) instead of the table."""
    if len(batch.bags) == 1 and batch.out_dir is None:
        opts = for_input(batch.bags[0], batch.out, True)
        print_one(opts, run_one(opts))
        return 0
    outs = batch.check()
    jobs = [(command, for_input(b, o, False), str(b), None if o is None else str(o)) for b, o in zip(batch.bags, outs)]
    t0 = time.perf_counter()
    done = _run_jobs(jobs, batch)
    if as_json:
        print(json.dumps([{k: (json.loads(v) if k == "json" else v) for k, v in r.items()} for r in done], indent=2))
    else:
        print(table([{k: v for k, v in r.items() if k != "json"} for r in done]))
    failed = sum(1 for r in done if r["status"] == FAILED)
    print(f"{len(done) - failed} of {len(done)} inputs done in {time.perf_counter() - t0:.1f} s"
          + (f" ({batch.jobs} jobs)" if batch.jobs > 1 else "") + (f"; {failed} failed" if failed else ""))
    for r in done:
        if r["status"] == FAILED:
            sys.stderr.write(f"iscr-fusion {command}: error: {r['error']}\n")
    return 2 if failed else 0


def _run_jobs(jobs: Sequence[tuple[str, Any, str, str | None]], batch: BatchOptions) -> list[dict[str, str]]:
    """Every job's row (:func:`work`), in order, one at a time or in ``batch.jobs`` processes."""
    rows: list[dict[str, str] | None] = [None] * len(jobs)
    if batch.jobs == 1 or len(jobs) == 1:
        for i, job in enumerate(jobs):
            rows[i] = work(*job)
            _progress(i, rows, len(jobs), batch.quiet)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context
        with single_threaded_workers(), ProcessPoolExecutor(max_workers=min(batch.jobs, len(jobs)),
                                                            mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(work, *job): i for i, job in enumerate(jobs)}
            for f in as_completed(futures):
                i = futures[f]
                rows[i] = f.result()
                _progress(i, rows, len(jobs), batch.quiet)
    return [r for r in rows if r is not None]


def _progress(i: int, rows: list[dict[str, str] | None], n: int, quiet: bool) -> None:
    if quiet:
        return
    r = rows[i]
    assert r is not None
    done = sum(1 for x in rows if x is not None)
    sys.stderr.write(f"[{done}/{n}] {r['input']}: {r['status']}\n")
    sys.stderr.flush()


def estimator_row(report: Any) -> dict[str, str]:
    """The table row of an estimator run (:class:`~iscr_fusion.cli.common.RunReport`)."""
    from ..evaluation.consistency import nis_statistics
    res = report.res
    st = nis_statistics(res.nis_tally if res.nis_tally is not None else res.nis)
    return {"method": res.method, "estimates": str(res.estimate_count), "messages": str(report.rec.n_messages),
            "estimator [s]": f"{res.elapsed_s:.2f}",
            "NIS/dof": f"{st['mean_per_dof']:.3f}" if st.get("count") else "-"}


def work(command: str, opts: Any, bag: str, out: str | None) -> dict[str, str]:
    """One job: ``run_one(opts)`` of ``iscr_fusion.cli.commands.<command>`` (``opts``: that
    command's options of the input ``bag``, written to ``out``); its table row."""
    module = importlib.import_module(f"iscr_fusion.cli.commands.{command}")
    t0 = time.perf_counter()
    row: dict[str, str] = {"input": bag}
    try:
        report = module.run_one(opts)
        row["status"] = "ok"
        row.update(module.summary_row(report))
    except IscrFusionError as exc:
        row.update(status=FAILED, error=f"{bag}: {exc}" if bag not in str(exc) else str(exc))
    except Exception as exc:  # a bug must not stop the other recordings; it is reported in full
        row.update(status=FAILED, error=f"{bag}: internal error ({type(exc).__name__}: {exc})")
    row["wall [s]"] = f"{time.perf_counter() - t0:.2f}"
    if out is not None:
        row["output"] = out if row["status"] != FAILED else "-"
    return row


def table(rows: list[dict[str, str]]) -> str:
    """A plain-text table of the rows (columns: every key, first seen first; failed rows show their error)."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols and k != "error":
                cols.append(k)
    if any("error" in r for r in rows):
        cols.append("error")
    cells = [[r.get(c, "") for c in cols] for r in rows]
    width = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, width))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, width)) for row in cells]
    return "\n".join(line.rstrip() for line in lines)
