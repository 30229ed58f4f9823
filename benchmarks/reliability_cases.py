"""Issue 15's table of bad inputs and faults against a command line, counted
(``python benchmarks/reliability_cases.py [--cli "PYTHON -m iscr_fusion"] [--pythonpath DIR]``).

Runs every case of ``tests/cli/test_reliability_table.py`` (each in a fresh copy of the test
workspace, under the 2 GB / 60 s limits of ``tests/reliability.py``) with the given command line
-- by default this checkout's ``iscr-fusion`` -- and prints, per row of the issue's table and in
all: the cases, how many ended with the expected status, with a traceback, with another status
than 0 or 2, past the time limit, with an input changed, and with a partial output left behind.
Point ``--pythonpath`` at an older checkout (``git archive COMMIT | tar -x -C DIR``) to count the
same cases before a change.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "cli")]


def main() -> None:
    from test_reliability_table import CASES, _setup

    from reliability import TIME_LIMIT_S, build_workspace, fresh_copy, leftovers, limits, tracebacks, tree_digest
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cli", default=str(Path(sys.executable).parent / "iscr-fusion"))
    p.add_argument("--pythonpath", default=None, help="prepended to PYTHONPATH of every run")
    a = p.parse_args()
    cli = shlex.split(a.cli)
    env = dict(os.environ)
    if a.pythonpath:
        env["PYTHONPATH"] = a.pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory() as tmp:
        ws = build_workspace(Path(tmp) / "workspace")
        rows: dict[str, Counter[str]] = {}
        for case in CASES:
            work = fresh_copy(ws, Path(tmp) / case.id)
            _setup(case, work)
            before = tree_digest(work)
            c = rows.setdefault(case.row, Counter())
            c["cases"] += 1
            try:
                pr = subprocess.Popen([*cli, *case.args], cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, env=env, preexec_fn=limits(case.fsize), stdin=subprocess.DEVNULL)
                if case.pipe_closed:  # stdout is a pipe whose reader has gone
                    assert pr.stdout is not None
                    pr.stdout.close()
                    err = pr.communicate(timeout=TIME_LIMIT_S)[1]
                else:
                    err = pr.communicate(timeout=TIME_LIMIT_S)[1]
                status = pr.returncode
            except subprocess.TimeoutExpired:
                pr.kill()
                pr.communicate()
                status, err = None, ""
                c["past the time limit"] += 1
            c["expected status"] += status == case.status
            c["traceback"] += tracebacks(err) > 0
            c["status not 0 or 2"] += status not in (0, 2, None, 141)
            kept = {k: v for k, v in before.items() if not any(k == o or k.startswith(o + "/") for o in case.outputs)}
            after = tree_digest(work, skip=case.outputs)
            c["input changed"] += any(k in kept and after.get(k) != v for k, v in kept.items())
            c["partial output left"] += bool(leftovers(work))
            subprocess.run(["chmod", "-R", "u+w", str(work)], check=False)
    total: Counter[str] = Counter()
    keys = ["cases", "expected status", "traceback", "status not 0 or 2", "past the time limit", "input changed",
            "partial output left"]
    print(f"{'row':<34}" + "".join(f"{k:>22}" for k in keys))
    for row, c in rows.items():
        total.update(c)
        print(f"{row:<34}" + "".join(f"{c[k]:>22}" for k in keys))
    print(f"{'all':<34}" + "".join(f"{total[k]:>22}" for k in keys))


if __name__ == "__main__":
    main()
