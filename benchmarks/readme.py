"""Copy the tables the commands wrote into ``README.md``: ``make readme`` (``python benchmarks/readme.py``).

The README's figures are never typed in by hand; each sits between two marker comments and is
replaced, whole, by what its command wrote:

* ``<!-- demo-table:start -->`` ... ``<!-- demo-table:end -->``: ``table.md`` of a demo output
  folder (``iscr-fusion demo --out DIR`` / ``make demo`` write it: the methods ranked by measured
  tip error, under a line saying where and how long it ran);
* ``<!-- demo-design-table:start -->`` ... ``<!-- demo-design-table:end -->``: ``design_table.md``
  of the same folder (the default robot beside its designed twin);
* ``<!-- bench-table:start -->`` ... ``<!-- bench-table:end -->``: the rows with an aim of the table
  ``make bench`` (``benchmarks/run_all.py --readme``) wrote into ``benchmarks/README.md``, under
  its "Measured with" line; the full table stays in ``benchmarks/README.md``;
* ``<!-- bench-ros-table:start -->`` ... ``<!-- bench-ros-table:end -->`` and
  ``<!-- bench-tune-table:start -->`` ... ``<!-- bench-tune-table:end -->``: the tables
  ``benchmarks/bench_ros.py --readme`` (the ROS node's latency over real DDS) and
  ``benchmarks/bench_tune.py --readme`` (hand-set against tuned noise), both run by ``make bench``,
  wrote into ``benchmarks/README.md``, whole; each copied when ``benchmarks/README.md`` has it.

Options: ``--demo DIR_OR_TABLE`` (default ``demo_output``), ``--bench FILE`` (default
``benchmarks/README.md``), ``--only demo|bench``, ``--readme FILE`` (default ``README.md``).
Everything outside the blocks is left byte for byte; a missing source or marker is one error line
and exit status 2, and the README is then not touched.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEMO, DESIGN, BENCH, ROS, TUNE = "demo-table", "demo-design-table", "bench-table", "bench-ros-table", "bench-tune-table"
"""The README's block names (markers ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``)."""
BENCH_BEGIN, BENCH_END = "<!-- bench:begin -->", "<!-- bench:end -->"
"""The markers ``run_all.py --readme`` writes its table between in ``benchmarks/README.md``."""
ROS_BEGIN, ROS_END = "<!-- bench-ros:begin -->", "<!-- bench-ros:end -->"
"""The markers ``bench_ros.py --readme`` writes its table between in ``benchmarks/README.md``."""
TUNE_BEGIN, TUNE_END = "<!-- bench-tune:begin -->", "<!-- bench-tune:end -->"
"""The markers ``bench_tune.py --readme`` writes its table between in ``benchmarks/README.md``."""
COPIED = {ROS: (ROS_BEGIN, ROS_END), TUNE: (TUNE_BEGIN, TUNE_END)}
"""README blocks copied whole from ``benchmarks/README.md``: name -> its markers there."""


class ReadmeError(Exception):
    """A source or a marker is missing, or a table is not in the expected form."""


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


def between(text: str, begin: str, end: str, where: str) -> tuple[int, int]:
    """Offsets of the text between the one ``begin`` and the one ``end`` after it."""
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ReadmeError(f"{where}: needs exactly one {begin} and one {end} "
                          f"(found {text.count(begin)} and {text.count(end)})")
    a, b = text.index(begin) + len(begin), text.index(end)
    if b < a:
        raise ReadmeError(f"{where}: {end} comes before {begin}")
    return a, b


def block(text: str, name: str, where: str = "README") -> str:
    """The content of block ``name`` (without the blank lines around it)."""
    a, b = between(text, *markers(name), where)
    return text[a:b].strip("\n")


def replace_block(text: str, name: str, content: str, where: str = "README") -> str:
    """``text`` with block ``name`` holding ``content`` (one line break after the start marker and
    before the end marker); everything else unchanged."""
    a, b = between(text, *markers(name), where)
    return text[:a] + "\n" + content.strip("\n") + "\n" + text[b:]


def cells(row: str) -> list[str]:
    """The cells of a Markdown table row ``| a | b |``."""
    return [c.strip() for c in row.strip().strip("|").split("|")]


def demo_table(path: Path, name: str = "table.md", first: str = "| rank |") -> str:
    """What ``iscr-fusion demo`` wrote in ``name`` (``path``: its output folder, or the file itself)
    whose table's header starts with ``first``."""
    table = path / name if path.is_dir() else path
    try:
        text = table.read_text()
    except OSError as exc:
        raise ReadmeError(f"{table}: cannot read the demo's table ({exc.strerror}); run make demo first") from None
    if not any(line.startswith(first) for line in text.splitlines()):
        raise ReadmeError(f"{table}: not the demo's table (no '{first}' header)")
    return text


def bench_aims(text: str, where: str = "benchmarks/README.md") -> str:
    """The rows with an aim of the table ``run_all.py --readme`` wrote between its markers in
    ``text``, under the table's "Measured with" line and header."""
    a, b = between(text, BENCH_BEGIN, BENCH_END, where)
    lines = text[a:b].strip("\n").splitlines()
    rows = [i for i, line in enumerate(lines) if line.startswith("|")]
    if len(rows) < 2:
        raise ReadmeError(f"{where}: no table between {BENCH_BEGIN} and {BENCH_END}; run make bench first")
    head = cells(lines[rows[0]])
    if "aim" not in head:
        raise ReadmeError(f"{where}: the table has no 'aim' column")
    aim = head.index("aim")
    kept = [lines[i] for i in rows[2:] if cells(lines[i])[aim]]
    intro = [line for line in lines[:rows[0]] if line.strip()]
    return "\n".join([*intro, "", lines[rows[0]], lines[rows[1]], *kept])


def machine() -> str:
    """CPU model, cores, system, Python and numpy versions, and the load average now."""
    import platform

    import numpy
    cpu = platform.processor() or "unknown CPU"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; Python "
            f"{platform.python_version()}, numpy {numpy.__version__}; load average {load:.1f} at start")


def write_bench_block(begin: str, end: str, text: str, title: str) -> Path:
    """Put ``text`` between ``begin`` and ``end`` in ``benchmarks/README.md`` (a section ``title``
    holding the markers is added at the end the first time); returns the file."""
    path = HERE / "README.md"
    old = path.read_text()
    if begin not in old:
        old = old.rstrip("\n") + f"\n\n## {title}\n\n{begin}\n{end}\n"
    a, b = between(old, begin, end, str(path))
    write_atomic(path, old[:a] + f"\n\n{text.strip()}\n\n" + old[b:])
    return path


def write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, path.stat().st_mode & 0o777)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def update(readme: Path, demo: Path | None, bench: Path | None) -> list[str]:
    """Replace the README's blocks from the given sources (all or none); returns the names replaced."""
    text = readme.read_text()
    done = []
    if demo is not None:
        text = replace_block(text, DEMO, demo_table(demo), str(readme))
        done.append(DEMO)
        if demo.is_dir() and markers(DESIGN)[0] in text:
            text = replace_block(text, DESIGN, demo_table(demo, "design_table.md", "| robot |"), str(readme))
            done.append(DESIGN)
    if bench is not None:
        try:
            source = bench.read_text()
        except OSError as exc:
            raise ReadmeError(f"{bench}: cannot read ({exc.strerror})") from None
        text = replace_block(text, BENCH, bench_aims(source, str(bench)), str(readme))
        done.append(BENCH)
        for name, (begin, end) in COPIED.items():
            if begin in source:
                a, b = between(source, begin, end, str(bench))
                text = replace_block(text, name, source[a:b], str(readme))
                done.append(name)
    write_atomic(readme, text)
    return done


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/readme.py", description=__doc__.splitlines()[0])
    p.add_argument("--demo", type=Path, default=ROOT / "demo_output", help="demo output folder or its table.md")
    p.add_argument("--bench", type=Path, default=HERE / "README.md", help="the file make bench wrote its table in")
    p.add_argument("--only", choices=["demo", "bench"], help="replace one block only")
    p.add_argument("--readme", type=Path, default=ROOT / "README.md")
    a = p.parse_args(argv)
    try:
        done = update(a.readme, a.demo if a.only != "bench" else None, a.bench if a.only != "demo" else None)
    except (ReadmeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{a.readme}: replaced {', '.join(done)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
