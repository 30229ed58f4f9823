"""Fuzzed command lines (hypothesis): every command and every flag that the parser declares (read
from it, so new commands and flags are fuzzed too), with hostile numbers (nan, inf, -1, 0,
1e308, huge integers), odd strings and paths (inputs as outputs, folders, devices, symlink
loops, missing folders).  Each run, in this process through ``main``, gives status 0 or the one
exit-2 line; never a traceback, a hang or an allocation past the bounds of ``fuzzing.bounded``;
never a changed input or a partial output.  Live sessions and viewers (``--udp``, ``--spawn``,
``--connect``) and the demo have their own tests."""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FAST, Tally, drive
from iscr_fusion.cli import main
from iscr_fusion.cli.parser import build_parser
from reliability import fresh_copy, leftovers, tree_digest

SKIP_COMMANDS = {"demo", "design", "prior", "ros", "ros-play"}
"""Long or live commands, each with its own bad-input tests (the demo: tests/cli/test_demo.py;
`design`, minutes of optimisation at valid flags: tests/cli/test_design_cli.py; `prior`, tens of
seconds of Cosserat rods at valid flags: tests/simulation/test_prior.py; the ROS node and
ros-play, which run until stopped: tests/ros/). Their flags are bounded like every other's."""
SKIP_FLAGS = {"--udp", "--spawn", "--connect", "--help", "-h", "--version"}
NUMBERS = ["nan", "inf", "-inf", "-1", "0", "-0", "1e-9", "0.5", "1", "2", "3", "1e308", "1e400", "99999999999999999999",
           "abc", "", "0x10", "1_000", "0.9999", "1.0"]
INPUTS = ["rec", "rec_sq", "rec.bag", "est_old", "prior_only", "big", "back", "equal", "unknown", "bad_strings",
          "r.yaml", "sc.yaml", "binary.yaml", "missing", "anydir", ".", "/dev/null", "loop", "/proc/self/status"]
OUTPUTS = ["new", "new.bag", "new.rrd", "rec", "rec/x", "r.yaml", "sc.yaml", "anydir", "est_old", "file.bag", ".",
           "nowhere/x", "loop", "proj", "/proc/x"]
"""Never a system device as an output: a regression must not be able to replace /dev/null (the table
test refuses a device of its own)."""
ALWAYS_PROTECTED = {"anydir", "proj"}
"""Folders that are no earlier output: no run may change them, whatever its flags."""
INPUT_FLAGS = {"--robot", "--scenario", "--truth", "--strings-msg"}


def protected(argv: list[str]) -> set[str]:
    """What a run may not change: its inputs (positionals and input flags) and :data:`ALWAYS_PROTECTED`
    (an earlier output that is not an input, e.g. a bag folder, may be replaced with --force)."""
    out = set(ALWAYS_PROTECTED)
    for i, a in enumerate(argv[1:], start=1):
        flag = argv[i - 1]
        if flag in INPUT_FLAGS or (not a.startswith("-") and not flag.startswith("-")):
            out.add(a.split("/")[0])
    return out


def commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {name: p for name, p in sub.choices.items() if name not in SKIP_COMMANDS}


COMMANDS = commands()


def values(action: argparse.Action) -> st.SearchStrategy[str]:
    if action.choices:
        return st.sampled_from([*map(str, action.choices), "bogus"])
    if action.type is Path or (action.metavar and any(k in str(action.metavar) for k in ("BAG", "yaml", "FILE", "DIR"))):
        wants_output = any(f in action.option_strings for f in ("--out", "--rrd", "--plots", "--journal"))
        return st.sampled_from(OUTPUTS if wants_output else INPUTS)
    if action.type is None:
        return st.sampled_from(["", "x", "pkg/msg/Name", "a/b", "position", "name", "\u00e9", "-"])
    return st.sampled_from(NUMBERS)


@st.composite
def argvs(draw):
    name = draw(st.sampled_from(sorted(COMMANDS)))
    parser = COMMANDS[name]
    argv = [name]
    for action in parser._actions:
        if any(f in SKIP_FLAGS for f in action.option_strings):
            continue
        if not action.option_strings:  # a positional
            if action.nargs != "?" or draw(st.booleans()):
                argv.append(draw(values(action)))
            continue
        if not draw(st.integers(0, 3)) == 0 and not action.required:
            continue
        flag = action.option_strings[-1]
        if action.nargs == 0:
            argv.append(flag)
        else:
            argv += [flag, draw(values(action))]
    if name in ("track", "smooth", "static", "simulate") and "--out" not in argv and draw(st.booleans()):
        argv += ["--out", "new"]
    return argv


def exercise(root: Path, argv: list[str]) -> int:
    err = io.StringIO()
    here = os.getcwd()
    os.chdir(root)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                status = main(argv)
            except SystemExit as exc:  # argparse: a bad flag
                status = int(exc.code or 0)
    finally:
        os.chdir(here)
    text = err.getvalue()
    assert status in (0, 2), (argv, status, text)
    if status == 2:
        assert text.count("\n") == 1, (argv, text)
    assert leftovers(root) == [], argv
    return status


def fuzz(cfg, name, workspace, tmp_path):
    tally = Tally(name)
    original = tree_digest(workspace.root)

    @cfg
    @given(argvs())
    def check(argv):
        root = tmp_path / "w"
        shutil.rmtree(root, ignore_errors=True)
        fresh_copy(workspace, root)
        if tally.run(lambda: exercise(root, argv)) == 2:
            tally.errors += 1
        keep = protected(argv)
        after = {k: v for k, v in tree_digest(root).items() if k.split("/")[0] in keep}
        assert after == {k: v for k, v in original.items() if k.split("/")[0] in keep}, argv

    return drive(tally, check)


def test_fuzzed_command_lines_run_or_give_one_error(workspace, tmp_path):
    fuzz(FAST, "command lines", workspace, tmp_path)

