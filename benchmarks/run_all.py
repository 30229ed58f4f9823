"""Every benchmark, one table: ``make bench`` (``python benchmarks/run_all.py [options]``).

Runs ``bench_kinematics``, ``bench_tracker``, ``bench_static``, ``bench_smoother`` and ``bench_commands``, each
in its own process, and prints one table headed by the machine it ran on (CPU model, cores,
Python and numpy versions, load).  Options:

* ``--baseline REF``: also run every benchmark on the tree of the git revision ``REF``
  (extracted with ``git archive`` into a temporary folder, run with the same interpreter and
  packages), side by side in the same run: the table then has a ``baseline`` column and the
  ratio.  The one-hour recording and the ``--jobs`` rows are run on this tree only unless
  ``--full-baseline``.
* ``--quick``: smaller smoother sizes (2,000 and 10,000), no one-hour recording, no ``--jobs`` rows.
* ``--readme``: write the table into ``benchmarks/README.md`` (between its markers).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; Python "
            f"{platform.python_version()}, numpy {numpy.__version__}; load average {load:.1f} at start")


def run(script: str, args: list[str], tree: Path) -> list[dict[str, Any]]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    p = subprocess.run([sys.executable, str(HERE / script), *args, "--json"], capture_output=True, text=True,
                       env=env, cwd=str(tree))
    if p.returncode != 0:
        sys.stderr.write(f"{script} on {tree} failed:\n{p.stderr[-3000:]}\n")
        return []
    return list(json.loads(p.stdout.strip().splitlines()[-1]))


def baseline_tree(ref: str, where: Path) -> Path:
    tree = where / "baseline"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def met(aim: str | None, v: float | None) -> str:
    if aim is None or v is None:
        return ""
    op, num = aim.split()
    x = float(num)
    ok = {"<": v < x, "<=": v <= x, ">": v > x, ">=": v >= x}[op]
    return "yes" if ok else "no"


def fmt(v: float | None, unit: str) -> str:
    if v is None:
        return "-"
    if unit in ("upd/s", "smp/s") or abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"


def table(rows: list[dict[str, Any]], base: dict[str, dict[str, Any]] | None, ref: str | None) -> str:
    head = ["group", "what", "this tree", "unit", "aim", "met"]
    if base is not None:
        head[3:3] = [f"baseline {ref}", "this / baseline"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" if i < 2 else "---:" for i in range(len(head))) + "|"]
    for r in rows:
        cells = [r["group"], r["what"].strip() + (f" ({r['note']})" if r["note"] else ""), fmt(r["value"], r["unit"])]
        if base is not None:
            b = base.get(r["key"])
            bv = None if b is None else b["value"]
            cells += [fmt(bv, r["unit"]), f"{r['value'] / bv:.2f}" if bv and r["value"] is not None else "-"]
        cells += [r["unit"], r["aim"] or "", met(r["aim"], r["value"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    ref = argv[argv.index("--baseline") + 1] if "--baseline" in argv else None
    sizes = ["2000", "10000"] if quick else ["2000", "10000", "50000"]
    plan = [("bench_kinematics.py", []), ("bench_tracker.py", []), ("bench_static.py", ["1000"]),
            ("bench_smoother.py", sizes),
            ("bench_commands.py", ["--quick"] if quick else [])]
    header = machine()
    print(header, flush=True)
    rows: list[dict[str, Any]] = []
    base: dict[str, dict[str, Any]] | None = None
    with tempfile.TemporaryDirectory() as d:
        btree = baseline_tree(ref, Path(d)) if ref else None
        for script, args in plan:
            print(f"running {script} ...", file=sys.stderr, flush=True)
            rows += run(script, args, ROOT)
            if btree is not None:
                bargs = args if "--full-baseline" in argv or script != "bench_commands.py" else ["--quick"]
                print(f"running {script} on {ref} ...", file=sys.stderr, flush=True)
                base = (base or {}) | {r["key"]: r for r in run(script, bargs, btree)}
    text = table(rows, base, ref)
    print(text)
    if "--readme" in argv:
        readme = HERE / "README.md"
        old = readme.read_text() if readme.exists() else f"# Benchmarks\n\n{BEGIN}\n{END}\n"
        a, b = old.index(BEGIN) + len(BEGIN), old.index(END)
        new = old[:a] + f"\n\nMeasured with `{' '.join(['make bench'] + ([f'BASELINE={ref}'] if ref else []))}` on " \
            f"{header}.\n\n{text}\n\n" + old[b:]
        readme.write_text(new)
        print(f"wrote {readme}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
