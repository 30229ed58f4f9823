"""Every fuzzer of the test suite with ten times more examples (``python benchmarks/fuzz_study.py
[--examples N] [--only NAME]``).

The test suite runs each fuzzer (``tests/*/test_fuzz_*.py``) with the 40 derandomised examples
of ``fuzzing.FAST``; this study runs the same fuzzers with ``fuzzing.SLOW`` (400 random examples
each, or ``N``), under the same bounds (2 GB of added address space, 20 s per example), and
prints per fuzzer the runs, the clean one-line errors and the tracebacks, then the totals.  A
traceback stops its fuzzer with hypothesis's shrunk example, is printed, and makes the study
exit with status 1 after the other fuzzers have run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), *(str(ROOT / "tests" / d) for d in ("kinematics", "simulation", "estimation",
                                                                          "io", "cli"))]


def fuzzers(cfg: object, tmp: Path) -> dict[str, Callable[[], object]]:
    """The fuzzers of the test suite by name, each with the inputs its test's fixtures build."""
    import test_fuzz_bags
    import test_fuzz_description
    import test_fuzz_flags
    import test_fuzz_scenario
    import test_fuzz_streams
    import test_fuzz_udp

    from iscr_fusion.cli import main as cli
    from reliability import build_workspace

    def bags() -> object:
        src = tmp / "bags"
        src.mkdir()
        for storage, name in test_fuzz_bags.STORAGES.items():
            assert cli(["simulate", "--robot", test_fuzz_bags.ROBOT, "--out", str(src / name), "--duration",
                        "2", "--rate", "10", "--storage", storage, "--quiet"]) == 0
        return test_fuzz_bags.fuzz(cfg, "damaged bags (mcap, sqlite3, ros1)", src, tmp / "w")

    def flags() -> object:
        ws = build_workspace(tmp / "workspace")
        (tmp / "f").mkdir()
        return test_fuzz_flags.fuzz(cfg, "command lines", ws, tmp / "f")

    def in_dir(name: str) -> Path:
        (tmp / name).mkdir()
        return tmp / name

    return {"descriptions": lambda: test_fuzz_description.fuzz_descriptions(cfg, "robot descriptions"),
            "description-text": lambda: test_fuzz_description.fuzz_text(cfg, "robot description text",
                                                                         in_dir("dt")),
            "description-yaml-edits": lambda: test_fuzz_description.fuzz_yaml_edits(
                cfg, "robot description YAML edits", in_dir("dy")),
            "scenarios": lambda: test_fuzz_scenario.fuzz(cfg, "scenarios"),
            "scenario-yaml-edits": lambda: test_fuzz_scenario.fuzz_yaml_edits(cfg, "scenario YAML edits",
                                                                                in_dir("sy")),
            "scenario-text": lambda: test_fuzz_scenario.fuzz_text(cfg, "scenario text", in_dir("st")),
            "streams": lambda: test_fuzz_streams.fuzz(cfg, "measurement streams (EKF, static, smoother)",
                                                      smoother=True),
            "packets": lambda: test_fuzz_udp.fuzz(cfg, "UDP packets"),
            "bags": bags, "flags": flags}


def main() -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--examples", type=int, default=None, help="examples per fuzzer (default: fuzzing.SLOW's)")
    p.add_argument("--only", default=None, help="run only the fuzzers whose name contains this")
    p.add_argument("-v", action="store_true", help="print the first traceback of each fuzzer in full")
    a = p.parse_args()
    from hypothesis import settings

    import fuzzing
    cfg = fuzzing.SLOW if a.examples is None else settings(fuzzing.SLOW, max_examples=a.examples)
    failed: list[str] = []
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name, run in fuzzers(cfg, Path(tmp)).items():
            if a.only and a.only not in name:
                continue
            t0 = time.perf_counter()
            try:
                run()
            except BaseException as exc:  # the shrunk failing example, re-raised by hypothesis
                if isinstance(exc, KeyboardInterrupt):
                    raise
                failed.append(name)
                print(f"{name}: FAILED {type(exc).__name__}: {str(exc)[:2000]}")
            print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    runs = sum(t.examples for t in fuzzing.TALLIES)
    errors = sum(t.errors for t in fuzzing.TALLIES)
    tracebacks = sum(len(t.tracebacks) for t in fuzzing.TALLIES)
    for t in fuzzing.TALLIES:  # what the tracebacks were: the last line of each distinct one
        tails = sorted({tb.strip().splitlines()[-1] for tb in t.tracebacks if tb.strip()})
        for tail in tails[:5]:
            print(f"  {t.name}: {tail}")
        if t.tracebacks and "-v" in sys.argv:
            print(t.tracebacks[0])
    print(f"\nall fuzzers: {runs} fuzzed runs, {errors} clean one-line errors, {tracebacks} tracebacks, "
          f"{len(failed)} fuzzers failed {failed} ({time.perf_counter() - t_all:.0f} s)")
    return 1 if failed or tracebacks else 0


if __name__ == "__main__":
    sys.exit(main())
