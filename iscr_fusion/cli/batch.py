"""Many recordings at once: ``iscr-fusion track|smooth|static|evaluate BAG1 BAG2 ... --jobs N``.

Each recording is one job: the command's own single-recording run (``run_one``) on that input,
writing ``--out-dir D/<input name>``, on a Dask cluster when ``--jobs N > 1`` (a local cluster of
N single-threaded worker processes that the command starts and stops) or ``--cluster ADDRESS``
(a running one): see :mod:`iscr_fusion.parallel`.  Every output is checked by the pre-flight
before any task is submitted, written by its task to a staged path, and moved into place once
every task of the run is complete (Ctrl-C leaves nothing).  A recording that fails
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
from ..parallel import IN_PROCESS, Engine, run_tasks
from .options import OutputOptions, Storage
from .outputs import OutputSet
from .preflight import Input
from .progress import Progress

FAILED = "failed"
def add_arguments(p: argparse.ArgumentParser, outputs: bool = True) -> None:
    """``--out-dir`` (when the command writes bags) and ``--jobs``."""
    if outputs:
        p.add_argument("--out-dir", type=Path, default=None, metavar="DIR",
                       help="with several inputs: write each output as DIR/<input name> (created if missing)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="with several inputs: run N of them at a time on a local Dask cluster of N "
                        "single-threaded worker processes (default 1: one after the other, no cluster)")
    cluster_argument(p)


def cluster_argument(p: argparse.ArgumentParser) -> None:
    """``--cluster ADDRESS|SCHEDULER_FILE``."""
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="send the tasks to a running Dask cluster: tcp://HOST:PORT or a scheduler file "
                        "(inputs and outputs on a file system its workers share; docs/cluster.md)")


def engine_of(args: argparse.Namespace) -> Engine:
    """Where a run's tasks go: ``--cluster`` if given, else ``--jobs`` local workers."""
    return Engine(jobs=int(getattr(args, "jobs", 1)), cluster=getattr(args, "cluster", None))


def output_path(out_dir: Path, bag: Path, storage: str) -> Path:
    """``out_dir/<input name>``: a ``.bag`` file for ROS 1 storage, else a ROS 2 folder."""
    stem = bag.name[:-4] if bag.name.endswith(".bag") else bag.name
    return out_dir / (f"{stem}.bag" if storage == "ros1" else stem)


@dataclass(frozen=True)
class BatchOptions:
    """How a command runs its inputs: the input ``bags``; ``writes`` (the command has
    ``--out-dir``) with ``out_dir``, the single ``out`` given (``--out``), its ``storage``;
    ``jobs`` in parallel; ``viewer`` (a rerun output asked for); ``quiet``; the ``shared``
    inputs every input's run reads (checked once, before any job); where the tasks run
    (``engine``: ``--jobs``, ``--cluster``) and ``force`` (replace existing outputs)."""

    bags: tuple[Path, ...]
    writes: bool
    out_dir: Path | None
    out: Path | None
    storage: Storage
    jobs: int
    viewer: bool
    quiet: bool
    shared: tuple[Input, ...] = ()
    engine: Engine = IN_PROCESS
    force: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace, shared: Sequence[Input] = (),
                  bags: Sequence[Path] | None = None) -> BatchOptions:
        """From the parsed arguments: ``bags`` (default ``args.bags``) and the ``shared`` inputs."""
        given = vars(args)
        out = OutputOptions.from_args(args)
        return cls(tuple(Path(b) for b in (args.bags if bags is None else bags)), "out_dir" in given,
                   given.get("out_dir"), out.out, out.storage, int(args.jobs), out.viewer, out.quiet, tuple(shared),
                   engine_of(args), out.force)

    def check(self) -> list[Path | None]:
        """Everything that refuses the whole command at once (one error line, not one failed row
        per input): ``--out`` with several inputs, a viewer, no ``--out-dir``, ``--jobs < 1``,
        the shared inputs, an ``--out-dir`` that is or lies inside an input, colliding output
        names.  Returns each input's output (None without ``--out-dir``); creates ``--out-dir``
        (see :meth:`created`)."""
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
        if not out_dir.exists():
            out_dir.mkdir(parents=True)
            _CREATED.add(out_dir)
        return list(outs)


_CREATED: set[Path] = set()
"""``--out-dir`` folders this process created (removed again, if empty, when a run leaves nothing)."""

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
    t0 = time.perf_counter()
    with _staged_outputs(outs, batch) as oset:
        staged = [None if o is None else oset.staged(o) for o in outs]
        cwd = os.getcwd()
        jobs = [(command, for_input(b, s, False), str(b), None if s is None else str(s), cwd)
                for b, s in zip(batch.bags, staged)]
        done = _run_jobs(jobs, batch, outs)
        oset.keep([o for o, r in zip(outs, done) if o is not None and r["status"] != FAILED])
        oset.commit()
    if as_json:
        print(json.dumps([{k: (json.loads(v) if k == "json" else v) for k, v in r.items()} for r in done], indent=2))
    else:
        print(table([{k: v for k, v in r.items() if k != "json"} for r in done]))
    failed = sum(1 for r in done if r["status"] == FAILED)
    print(f"{len(done) - failed} of {len(done)} inputs done in {time.perf_counter() - t0:.1f} s"
          + (f" ({batch.engine.describe()})" if batch.engine.distributed else "")
          + (f"; {failed} failed" if failed else ""))
    for r in done:
        if r["status"] == FAILED:
            sys.stderr.write(f"iscr-fusion {command}: error: {r['error']}\n")
    return 2 if failed else 0


@contextmanager
def _staged_outputs(outs: Sequence[Path | None], batch: BatchOptions) -> Iterator[OutputSet]:
    """One :class:`OutputSet` for every output of the run, checked by the pre-flight before any task
    is submitted; the tasks write its staged paths and the set is committed once all are complete
    (nothing is visible before; a refused, failed or interrupted run leaves nothing, and an
    ``--out-dir`` it created is removed again)."""
    from .preflight import bag_output, preflight
    try:
        with preflight([], [bag_output(o, batch.storage, "--out-dir") for o in outs if o is not None],
                       batch.force) as oset:
            yield oset
    except BaseException:
        if batch.out_dir is not None and batch.out_dir in _CREATED:
            try:
                batch.out_dir.rmdir()  # only if empty: never anything a task or the user put there
            except OSError:
                pass
        raise


def _run_jobs(jobs: Sequence[tuple[str, Any, str, str | None, str]], batch: BatchOptions,
              outs: Sequence[Path | None]) -> list[dict[str, str]]:
    """Every job's row (:func:`work`), in order, where ``batch.engine`` says (a progress bar over
    the tasks, and a line per task above it); a row's output is its final path."""
    rows: list[dict[str, str] | None] = [None] * len(jobs)
    with Progress(jobs[0][0] if jobs else "batch", total=len(jobs), quiet=batch.quiet, unit="task") as bar:
        def done_one(i: int, row: dict[str, str]) -> None:
            final = outs[i]
            if final is not None and row["status"] != FAILED:
                row["output"] = str(final)
            rows[i] = row
            bar.update()
            bar.write(f"[{sum(1 for x in rows if x is not None)}/{len(jobs)}] {row['input']}: {row['status']}")

        run_tasks(work, jobs, batch.engine, done_one, name=jobs[0][0] if jobs else "batch", quiet=batch.quiet)
    return [r for r in rows if r is not None]


def estimator_row(report: Any) -> dict[str, str]:
    """The table row of an estimator run (:class:`~iscr_fusion.cli.common.RunReport`)."""
    from ..evaluation.consistency import nis_statistics
    res = report.res
    st = nis_statistics(res.nis_tally if res.nis_tally is not None else res.nis)
    return {"method": res.method, "estimates": str(res.estimate_count), "messages": str(report.rec.n_messages),
            "estimator [s]": f"{res.elapsed_s:.2f}",
            "NIS/dof": f"{st['mean_per_dof']:.3f}" if st.get("count") else "-"}


def work(command: str, opts: Any, bag: str, out: str | None, cwd: str | None = None) -> dict[str, str]:
    """One task: ``run_one(opts)`` of ``iscr_fusion.cli.commands.<command>`` (``opts``: that
    command's options of the input ``bag``, written to ``out``); its table row.

    ``out`` is the output's staged path, private to the run: what an earlier attempt of this task
    left there (its worker was lost) is removed first, so a task run twice writes once.  ``cwd``
    is the folder of the command that submitted the task (relative paths are relative to it, on
    a cluster's worker too)."""
    module = importlib.import_module(f"iscr_fusion.cli.commands.{command}")
    t0 = time.perf_counter()
    row: dict[str, str] = {"input": bag}
    here = os.getcwd()
    try:
        if cwd is not None and cwd != here:
            os.chdir(cwd)
        if out is not None and os.path.lexists(out):
            _remove_output(Path(out))
        report = module.run_one(opts)
        row["status"] = "ok"
        row.update(module.summary_row(report))
    except IscrFusionError as exc:
        row.update(status=FAILED, error=f"{bag}: {exc}" if bag not in str(exc) else str(exc))
    except Exception as exc:  # a bug must not stop the other recordings; it is reported in full
        row.update(status=FAILED, error=f"{bag}: internal error ({type(exc).__name__}: {exc})")
    finally:
        if os.getcwd() != here:
            os.chdir(here)
    row["wall [s]"] = f"{time.perf_counter() - t0:.2f}"
    if out is not None:
        row["output"] = out if row["status"] != FAILED else "-"  # the final path replaces it (run_batch)
    return row


def _remove_output(path: Path) -> None:
    import shutil
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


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
