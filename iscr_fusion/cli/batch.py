"""Many recordings at once: ``iscr-fusion track|smooth|static|evaluate BAG1 BAG2 ... --jobs N``.

Each recording is one job: the command's own single-recording run (``run_one``) on that input,
writing ``--out-dir D/<input name>`` atomically, in a separate process when ``--jobs N > 1``
on a Dask cluster when ``--jobs N > 1`` (a local cluster of N single-threaded worker processes
that the command starts and stops) or ``--cluster ADDRESS`` (a running one): see
:mod:`iscr_fusion.parallel`.  Every output is checked by the pre-flight before any task is
submitted, written by its task to a staged path, and moved into place once every task of the
run is complete (Ctrl-C leaves nothing).  A recording that fails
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
from pathlib import Path
from typing import Any

from ..errors import IscrFusionError
from ..parallel import Engine, run_tasks
from .options import OutputOptions
from .outputs import OutputSet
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


def output_path(out_dir: Path, bag: Path, storage: str) -> Path:
    """``out_dir/<input name>``: a ``.bag`` file for ROS 1 storage, else a ROS 2 folder."""
    stem = bag.name[:-4] if bag.name.endswith(".bag") else bag.name
    return out_dir / (f"{stem}.bag" if storage == "ros1" else stem)


def _check_shared(args: argparse.Namespace, bags: Sequence[Path], out_dir: Path | None) -> None:
    """What every input's run shares is checked once, before any job: the robot description and
    the strings message definition, and an ``--out-dir`` that is none of the inputs and inside
    none (one error line for the whole command, not one failed row per input)."""
    from .preflight import file_input, preflight
    robot = getattr(args, "robot", None)
    preflight([file_input(robot, "robot description") if robot is not None else None,
               file_input(getattr(args, "strings_msg", None), "message definition")], [])
    if out_dir is None:
        return
    where = out_dir.resolve()
    for b in bags:
        bw = Path(b).resolve()
        if where == bw or bw in where.parents:
            raise IscrFusionError(f"{out_dir}: --out-dir would write into the input {b}")


def run_batch(command: str, args: argparse.Namespace, run_one: Callable[[argparse.Namespace], Any],
              print_one: Callable[[argparse.Namespace, Any], None] | None = None, as_json: bool = False) -> int:
    """Run ``run_one`` on every input of ``args.bags``; see the module docstring.  ``print_one``
    prints a single input's report (default: the estimator summary); ``as_json`` prints the
    rows of several inputs as JSON (their ``json`` field parsed) instead of the table."""
    bags: list[Path] = list(args.bags)
    out_dir: Path | None = getattr(args, "out_dir", None)
    if len(bags) == 1 and out_dir is None:
        args.bag = bags[0]
        report = run_one(args)
        if print_one is not None:
            print_one(args, report)
        else:
            from .common import print_summary
            print_summary(OutputOptions.from_args(args), report)
        return 0
    writes = hasattr(args, "out_dir")
    if getattr(args, "out", None) is not None:
        raise IscrFusionError("with several inputs give --out-dir DIR, not --out")
    opts = OutputOptions.from_args(args)
    if opts.viewer:
        raise IscrFusionError("--rrd, --spawn and --connect take one input at a time")
    if writes and out_dir is None:
        raise IscrFusionError("several inputs need --out-dir DIR for their outputs")
    if args.jobs < 1:
        raise IscrFusionError(f"--jobs must be at least 1, got {args.jobs}")
    _check_shared(args, bags, out_dir)
    outs: list[Path | None] = [output_path(out_dir, b, opts.storage) if out_dir is not None else None for b in bags]
    named = [o for o in outs if o is not None]
    if len(set(named)) != len(named):
        raise IscrFusionError("two inputs have the same name: their outputs in --out-dir would collide")
    created = False
    if out_dir is not None:
        if out_dir.exists() and not out_dir.is_dir():
            raise IscrFusionError(f"{out_dir}: not a directory")
        created = not out_dir.exists()
        out_dir.mkdir(parents=True, exist_ok=True)
    engine = engine_of(args)
    ns = {k: _absolute(v) for k, v in vars(args).items() if k != "func"}
    t0 = time.perf_counter()
    with _staged_outputs(outs, opts.storage, bool(getattr(args, "force", False)), created) as oset:
        staged = [None if o is None else str(oset.staged(o)) for o in outs]
        jobs = [(command, ns, str(_absolute(b)), s, str(b)) for b, s in zip(bags, staged)]
        rows: list[dict[str, str] | None] = [None] * len(jobs)

        with Progress(command, total=len(jobs), quiet=opts.quiet, unit="task") as bar:
            def done_one(i: int, row: dict[str, str]) -> None:
                if outs[i] is not None and row["status"] != FAILED:
                    row["output"] = str(outs[i])
                rows[i] = row
                bar.update()
                bar.write(f"[{sum(1 for x in rows if x is not None)}/{len(jobs)}] {row['input']}: {row['status']}")

            run_tasks(work, jobs, engine, done_one, name=command, quiet=opts.quiet)
        oset.keep([o for o, r in zip(outs, rows) if o is not None and r is not None and r["status"] != FAILED])
        oset.commit()
    done = [r for r in rows if r is not None]
    if as_json:
        print(json.dumps([{k: (json.loads(v) if k == "json" else v) for k, v in r.items()} for r in done], indent=2))
    else:
        print(table([{k: v for k, v in r.items() if k != "json"} for r in done]))
    failed = sum(1 for r in done if r["status"] == FAILED)
    print(f"{len(done) - failed} of {len(done)} inputs done in {time.perf_counter() - t0:.1f} s"
          + (f" ({engine.describe()})" if engine.distributed else "") + (f"; {failed} failed" if failed else ""))
    for r in done:
        if r["status"] == FAILED:
            sys.stderr.write(f"iscr-fusion {command}: error: {r['error']}\n")
    return 2 if failed else 0


def engine_of(args: argparse.Namespace) -> Engine:
    """Where the run's tasks go: ``--cluster`` if given, else ``--jobs`` local workers."""
    return Engine(jobs=getattr(args, "jobs", 1), cluster=getattr(args, "cluster", None))


def _absolute(v: Any) -> Any:
    """Paths (and lists of paths) made absolute: a cluster's workers do not run in this folder."""
    if isinstance(v, Path):
        return Path(os.path.abspath(v))
    if isinstance(v, list) and v and all(isinstance(x, Path) for x in v):
        return [Path(os.path.abspath(x)) for x in v]
    return v


@contextmanager
def _staged_outputs(outs: Sequence[Path | None], storage: str, force: bool, created: bool) -> Iterator[OutputSet]:
    """One :class:`OutputSet` for every output of the run, checked by the pre-flight before any task
    is submitted; the tasks write its staged paths and the set is committed once all are complete
    (nothing is visible before; a refused, failed or interrupted run leaves nothing, and an
    ``--out-dir`` it created is removed again)."""
    from .preflight import bag_output, preflight
    try:
        with preflight([], [bag_output(o, storage, "--out-dir") for o in outs if o is not None], force) as oset:
            yield oset
    except BaseException:
        if created and outs and outs[0] is not None:
            try:
                outs[0].parent.rmdir()  # only if empty: never anything a task or the user put there
            except OSError:
                pass
        raise


def estimator_row(report: Any) -> dict[str, str]:
    """The table row of an estimator run (:class:`~iscr_fusion.cli.common.RunReport`)."""
    from ..evaluation.consistency import nis_statistics
    res = report.res
    st = nis_statistics(res.nis_tally if res.nis_tally is not None else res.nis)
    return {"method": res.method, "estimates": str(res.estimate_count), "messages": str(report.rec.n_messages),
            "estimator [s]": f"{res.elapsed_s:.2f}",
            "NIS/dof": f"{st['mean_per_dof']:.3f}" if st.get("count") else "-"}


def work(command: str, ns: dict[str, Any], bag: str, out: str | None, shown: str | None = None) -> dict[str, str]:
    """One task: ``run_one`` of ``iscr_fusion.cli.commands.<command>`` on ``bag``; its table row.

    ``out`` is the output's staged path, private to the run: what an earlier attempt of this task
    left there (its worker was lost) is removed first, so a task run twice writes once.
    ``shown`` is the input as the user gave it (default ``bag``)."""
    module = importlib.import_module(f"iscr_fusion.cli.commands.{command}")
    args = argparse.Namespace(**ns)
    args.bag = Path(bag)
    if hasattr(args, "out"):
        args.out = None if out is None else Path(out)
        if out is not None and os.path.lexists(out):
            _remove_output(Path(out))
    args.quiet = True
    t0 = time.perf_counter()
    bag = shown if shown is not None else bag
    row: dict[str, str] = {"input": bag}
    try:
        report = module.run_one(args)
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
