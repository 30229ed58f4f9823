"""The input rows of issue 23's table through the real CLI (a subprocess under the limits of
``reliability``): a corrupted compiled-kernel cache, a YAML of a few KB that would take gigabytes,
YAML read two ways, results that were silently wrong, messages that hid the useful part.

Each case runs in a fresh copy of the shared workspace (``reliability.build_workspace``) with the
inputs of :func:`add_inputs`, and must give its exit status, its one line (status 2: the only
line on stderr; status 0: a warning line that ``--quiet`` does not hide), no traceback, every
input's bytes unchanged (a hash of the tree) and no partial output.
"""
from __future__ import annotations

import copy
import os
import re
import shutil
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from reliability import (
    EXE,
    ROBOT_YAML,
    TIME_LIMIT_S,
    _write_bag,
    fresh_copy,
    leftovers,
    limits,
    tracebacks,
    tree_digest,
)

R = ("--robot", "r.yaml")
WARNING = r"^iscr-fusion: warning: "
NUMBA_DIR = "kernel_cache"
"""The compiled-kernel cache of a case (``NUMBA_CACHE_DIR``), a copy of this process's cache."""


@dataclass(frozen=True)
class Case:
    """One command and what it must do (see the module docstring); ``cache`` damages the copied
    compiled-kernel cache that way before the run."""

    id: str
    row: str
    args: tuple[str, ...]
    status: int
    message: str
    outputs: tuple[str, ...] = ()
    cache: str | None = None
    warnings: int = 0


def _nested_aliases(depth: int) -> str:
    """A description whose first ``encoder_sigma`` is ``depth`` levels of lists of 9 (the anchored
    list of the level below, then 8 aliases of it), on one line: 9^depth leaves in a few hundred
    bytes (from depth 7 on, more than a million nodes)."""
    value = "&a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"
    for k in range(1, depth + 1):
        value = f"&a{k} [{value}, {', '.join([f'*a{k - 1}'] * 8)}]"
    text = yaml.safe_dump(ROBOT_YAML, sort_keys=False)
    return text.replace("encoder_sigma: 0.0005", f"encoder_sigma: {value}", 1)


def add_inputs(root: Path) -> None:
    """The inputs of these cases, beside the shared workspace's."""
    from iscr_fusion.cli import main
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.io.bags import read_for_robot
    from iscr_fusion.io.journal import MAGIC
    from iscr_fusion.kinematics.robot import Robot
    text = (root / "r.yaml").read_text()
    (root / "bomb5.yaml").write_text(_nested_aliases(5))
    (root / "bomb7.yaml").write_text(_nested_aliases(7))
    (root / "bomb9.yaml").write_text(_nested_aliases(9))
    (root / "dup_length.yaml").write_text(text.replace("    length: 0.25\n", "    length: 0.25\n    length: 25.0\n", 1))
    assert (root / "dup_length.yaml").read_text() != text
    (root / "dup_name.yaml").write_text(text.replace("name: iscr\n", "name: iscr\nname: other\n", 1))
    sc = (root / "sc.yaml").read_text()
    (root / "dup_duration.yaml").write_text(sc.replace("duration:", "duration: 3.0\nduration:", 1))
    assert "duration: 3.0" in (root / "dup_duration.yaml").read_text()
    lines = text.splitlines(keepends=True)
    i = next(k for k, ln in enumerate(lines) if ln.startswith("  - type: continuum"))
    lines[i + 1] = "\t" + lines[i + 1].lstrip(" ")
    (root / "tab.yaml").write_text("".join(lines))
    big = copy.deepcopy(ROBOT_YAML)
    big["chain"][3]["strings"][0]["name"] = "s" * (1 << 20)
    (root / "long_name.yaml").write_text(yaml.safe_dump(big, width=1 << 22))
    (root / "sexagesimal.yaml").write_text(text.replace("phase_deg: 90,", "phase_deg: 1:30,", 1))
    assert "1:30" in (root / "sexagesimal.yaml").read_text()
    (root / "crlf.yaml").write_bytes(text.replace("\n", "\r\n").encode())
    robot = Robot.from_yaml(root / "r.yaml")
    ms = read_for_robot(root / "rec", robot).measurements
    strings = set(robot.string_names)
    _write_bag(root / "other_strings", [Measurement(m.t_ns, m.kind, {f"other/{k}" if k in strings else k: v
                                                                     for k, v in m.readings.items()})
                                        for m in ms], robot)
    _write_bag(root / "no_joints", [m for m in ms if m.kind == "strings"], robot)
    assert main(["simulate", *[str(a) for a in ("--robot", root / "r.yaml", "--out", root / "rec_half",
                                                "--duration", "5", "--rate", "10", "--quiet")]]) == 0
    (root / "live.journal").write_bytes(MAGIC + bytes(64))
    shutil.copytree(root / "est_old", root / "est_flip")
    f = next((root / "est_flip").glob("*.mcap"))
    data = bytearray(f.read_bytes())
    data[len(data) // 3] ^= 0x04
    f.write_bytes(bytes(data))
    from iscr_fusion.kinematics import _kernel_cache
    assert _kernel_cache.ROOT is not None, _kernel_cache.WHY
    shutil.copytree(_kernel_cache.ROOT, root / NUMBA_DIR)
    os.chmod(root / NUMBA_DIR, 0o700)


def cases() -> list[Case]:
    cache = "a corrupted compiled-kernel cache"
    bomb = "a 3.7 KB YAML takes gigabytes"
    two = "YAML read two ways"
    wrong = "silently wrong"
    hidden = "messages that hide the useful part"
    analyze = ("analyze", *R, "--samples", "1")
    damaged = r"compiled-kernel cache in \S+ was damaged \(\w+.*\); rebuilding it"
    return [
        Case("cache_truncated_nbc", cache, analyze, 0, damaged, (NUMBA_DIR,), cache="truncate", warnings=1),
        Case("cache_random_nbi", cache, analyze, 0, damaged, (NUMBA_DIR,), cache="random_index", warnings=1),
        Case("cache_zero_length_files", cache, analyze, 0, damaged, (NUMBA_DIR,), cache="zero", warnings=1),
        Case("aliases_depth_5", bomb, ("summary", "--robot", "bomb5.yaml"), 2,
             r"bomb5.yaml: chain\[0\] \(j1\)\.encoder_sigma: must be a finite number, got \[\[\[\[.{0,60}$"),
        Case("aliases_depth_7", bomb, ("summary", "--robot", "bomb7.yaml"), 2,
             r"bomb7.yaml: not valid YAML at line \d+, column \d+: aliases expand this value to more than 1000000 nodes"),
        Case("aliases_depth_9", bomb, ("track", "rec", "--robot", "bomb9.yaml", "--out", "t"), 2,
             r"bomb9.yaml: not valid YAML at line \d+, column \d+: aliases expand this value to more than 1000000 nodes"),
        Case("scenario_aliases", bomb, ("simulate", *R, "--scenario", "bomb9.yaml", "--out", "t"), 2,
             r"bomb9.yaml: not valid YAML at line \d+, column \d+: aliases expand"),
        Case("ros_robot_parameter_aliases", bomb, ("ros", "--ros-args", "-p", "robot:=bomb9.yaml"), 2,
             r"bomb9.yaml: not valid YAML at line \d+, column \d+: aliases expand"),
        Case("duplicate_length_summary", two, ("summary", "--robot", "dup_length.yaml"), 2,
             r"dup_length.yaml: not valid YAML at line \d+, column 5: duplicate key 'length' \(first at line \d+\)"),
        Case("duplicate_length_track", two, ("track", "rec", "--robot", "dup_length.yaml", "--out", "t"), 2,
             r"duplicate key 'length'"),
        Case("duplicate_length_design", two, ("design", "--robot", "dup_length.yaml", "--out", "d.yaml",
                                              "--starts", "1", "--quiet"), 2, r"duplicate key 'length'"),
        Case("duplicate_name", two, ("summary", "--robot", "dup_name.yaml"), 2,
             r"not valid YAML at line \d+, column 1: duplicate key 'name'"),
        Case("duplicate_scenario_duration", two, ("simulate", *R, "--scenario", "dup_duration.yaml", "--out", "t"),
             2, r"dup_duration.yaml: not valid YAML at line \d+, column 1: duplicate key 'duration'"),
        Case("sexagesimal_read_two_ways_by_design", two, ("design", "--robot", "sexagesimal.yaml", "--out", "d.yaml",
                                                          "--starts", "1", "--quiet"), 2,
             r"sexagesimal.yaml: chain\[3\]\.strings\[1\]\.phase_deg: YAML 1.1 \(every command\) reads 90, "
             r"YAML 1.2 reads '1:30'"),
        Case("another_robots_strings", wrong, ("track", "other_strings", *R, "--out", "t", "--quiet"), 0,
             WARNING + r"other_strings: none of the \d+ /iscr/strings messages has a usable reading of iscr's "
                       r"sensors \(\d+ readings with unknown names such as other/seg1/s1.*\): estimated from the "
                       r"joints and tendons alone", ("t",), warnings=1),
        Case("another_robots_strings_static", wrong, ("static", "other_strings", *R, "--out", "t", "--quiet"), 0,
             WARNING + r"other_strings: none of the \d+ /iscr/strings messages", ("t",), warnings=1),
        Case("joints_topic_empty", wrong, ("track", "no_joints", *R, "--out", "t", "--quiet"), 0,
             WARNING + r"no_joints: /joint_states has no messages \(in the time window\): estimated from the "
                       r"strings alone", ("t",), warnings=1),
        Case("joints_topic_empty_smooth", wrong, ("smooth", "no_joints", *R, "--out", "t", "--quiet"), 0,
             WARNING + r"no_joints: /joint_states has no messages", ("t",), warnings=1),
        Case("evaluate_against_half_the_truth", wrong, ("evaluate", "est_old", "--truth", "rec_half"), 0,
             WARNING + r"est_old: the truth covers only \d+ of its 101 estimates \(\d+%, fewer than 90%\)",
             warnings=1),
        Case("evaluate_json_still_warns", wrong, ("evaluate", "est_old", "--truth", "rec_half", "--json"), 0,
             WARNING + r"est_old: the truth covers only", warnings=1),
        Case("mcap_bit_flipped", wrong, ("evaluate", "est_flip", "--truth", "rec"), 2,
             r"est_flip: cannot read bag \(ReaderError: Chunk checksum mismatch"),
        Case("design_keeps_crlf", wrong, ("design", "--robot", "crlf.yaml", "--out", "d.yaml", "--starts", "1",
                                          "--quiet"), 0, r"", ("d.yaml", "d_tip_std.png")),
        Case("tab_in_yaml", hidden, ("summary", "--robot", "tab.yaml"), 2,
             r"tab.yaml: not valid YAML at line \d+, column 1: found character '\\t' that cannot start any token "
             r"\(while scanning for the next token\); indent with spaces"),
        Case("megabyte_name", hidden, ("summary", "--robot", "long_name.yaml"), 2,
             r"\.name: must be at most 256 characters, got 1048576: 'sss.{0,60}$"),
        Case("journal_given_as_estimate_bag", hidden, ("evaluate", "live.journal", "--truth", "rec"), 2,
             r"live.journal: is the journal of a live session, not a bag: recover it into a bag with "
             r"'iscr-fusion track live.journal --robot ROBOT.yaml --out BAG'"),
        Case("journal_given_as_truth_bag", hidden, ("evaluate", "est_old", "--truth", "live.journal"), 2,
             r"live.journal: is the journal of a live session, not a bag"),
        Case("bad_ros_args", hidden, ("ros", *R, "--ros-args", "-p", "robot:="), 2,
             r"cannot start ROS 2 \(RCLError: bad --ros-args: Couldn't parse parameter override rule: '-p robot:='\)$"),
        Case("unknown_ros_args", hidden, ("ros", *R, "--ros-args", "--bogus"), 2,
             r"bad --ros-args: unknown ROS arguments \['--bogus'\]"),
    ]


CASES = cases()


def _damage(case: Case, work: Path) -> None:
    """Damage the ``_readings`` kernel's files of the copied cache (the one every run calls)."""
    files = sorted((work / NUMBA_DIR).rglob("_compiled._readings-*"))
    nbis = [p for p in files if p.suffix == ".nbi"]
    nbcs = [p for p in files if p.suffix == ".nbc"]
    assert nbis and nbcs, files
    for nbc in nbcs:  # every compiled signature (and every copy of the source the cache holds): any may be loaded
        if case.cache == "truncate":
            nbc.write_bytes(nbc.read_bytes()[:200])
        elif case.cache != "random_index":
            nbc.write_bytes(b"")
    for nbi in nbis:
        if case.cache == "random_index":
            nbi.write_bytes(np.random.default_rng(3).bytes(512))
        elif case.cache != "truncate":
            nbi.write_bytes(b"")


def _run(case: Case, ws, base: Path) -> dict:
    started = time.perf_counter()
    work = fresh_copy(ws, base / case.id)
    if case.cache:
        _damage(case, work)
    before = tree_digest(work)
    env = dict(os.environ, PYTHONFAULTHANDLER="0", NUMBA_CACHE_DIR=str(work / NUMBA_DIR))
    try:
        r = subprocess.run([EXE, *case.args], cwd=work, capture_output=True, text=True, timeout=TIME_LIMIT_S,
                           preexec_fn=limits(), env=env, stdin=subprocess.DEVNULL)
        status, out, err = r.returncode, r.stdout, r.stderr
    except subprocess.TimeoutExpired as exc:
        status, out, err = -1, "", f"timed out after {exc.timeout} s\n"
    after = tree_digest(work, skip=case.outputs)
    kept = {k: v for k, v in before.items() if not any(k == o or k.startswith(o + "/") for o in case.outputs)}
    again = None
    if case.cache and status == 0:  # rebuilt: the next run says nothing
        again = subprocess.run([EXE, *case.args], cwd=work, capture_output=True, text=True, timeout=TIME_LIMIT_S,
                               preexec_fn=limits(), env=env, stdin=subprocess.DEVNULL)
    return {"status": status, "out": out, "err": err, "unchanged": after == kept,
            "changed": sorted(set(after.items()) ^ set(kept.items()))[:6],
            "outputs": [o for o in case.outputs if (work / o).exists()], "leftovers": leftovers(work),
            "work": work, "again": again, "seconds": time.perf_counter() - started}


@pytest.fixture(scope="module")
def input_workspace(workspace, tmp_path_factory):
    from reliability import Workspace
    root = fresh_copy(workspace, tmp_path_factory.mktemp("input") / "ws")
    add_inputs(root)
    return Workspace(root)


@pytest.fixture(scope="module")
def results(input_workspace, tmp_path_factory):
    base = tmp_path_factory.mktemp("input_cases")
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {c.id: pool.submit(_run, c, input_workspace, base) for c in CASES}
        out = {k: f.result() for k, f in futures.items()}
    print(f"\ninput rows: {len(CASES)} cases in {len({c.row for c in CASES})} rows, "
          f"{sum(r['status'] == c.status for c, r in zip(CASES, out.values()))} with the expected status, "
          f"{sum(tracebacks(r['err']) for r in out.values())} tracebacks; slowest: "
          + ", ".join(f"{k} {v['seconds']:.1f} s" for k, v in sorted(out.items(), key=lambda kv: -kv[1]["seconds"])[:5]))
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_input_row(case, results):
    r = results[case.id]
    where = f"{case.row}: iscr-fusion {' '.join(case.args)}\nstdout: {r['out'][-800:]}\nstderr: {r['err'][-1500:]}"
    assert tracebacks(r["err"]) == 0, where
    assert r["status"] == case.status, where
    assert len(r["err"]) < 1000, where  # every line bounded
    if case.status == 2:
        assert r["err"].count("\n") == 1 and r["err"].startswith("iscr-fusion "), where
        assert re.search(case.message, r["err"].rstrip("\n")), where
    else:
        warnings = [ln for ln in r["err"].splitlines() if ln.startswith("iscr-fusion: warning: ")]
        assert len(warnings) == case.warnings, where
        assert re.search(case.message, r["err"], re.MULTILINE), where
    assert r["unchanged"], f"{where}\nchanged: {r['changed']}"
    assert r["leftovers"] == [], where
    assert r["outputs"] == list(case.outputs), where
    if r["again"] is not None:
        assert r["again"].returncode == 0 and "warning" not in r["again"].stderr, r["again"].stderr


def test_design_keeps_crlf_line_endings(results):
    w = results["design_keeps_crlf"]["work"]
    data = (w / "d.yaml").read_bytes()
    assert data.count(b"\n") == data.count(b"\r\n") > 50  # every line ends in CRLF, none in a bare LF
    from iscr_fusion.kinematics.robot import Robot
    assert Robot.from_yaml(w / "d.yaml").string_names == Robot.from_yaml(w / "r.yaml").string_names


def test_outputs_with_warnings_are_complete(results):
    """The runs that warned still wrote whole estimate bags (with mcap chunk CRCs that validate)."""
    from mcap.reader import make_reader

    from iscr_fusion.io.bags import read_estimates
    for case in ("another_robots_strings", "joints_topic_empty", "joints_topic_empty_smooth"):
        bag = results[case]["work"] / "t"
        est = read_estimates(bag)
        assert len(est.t_ns) == 101 and np.all(np.isfinite(est.tip)), case
        with open(next(bag.glob("*.mcap")), "rb") as f:
            n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
        assert n >= 300, case
