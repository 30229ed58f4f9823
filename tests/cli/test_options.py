"""Options typed at the command-line boundary: the ``Literal`` choices are the conventions' names,
every command reads its parsed arguments without writing into them, and ``tune``, ``design`` and
``urdf`` refuse bad input in the one pre-flight (one line, exit status 2, nothing written)."""
from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import os
from pathlib import Path

import pytest

from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.cli.commands import COMMANDS
from iscr_fusion.cli.options import (
    MOTION_CHOICES,
    PROPAGATION_CHOICES,
    STORAGE_CHOICES,
    OutputOptions,
    one_of,
)
from iscr_fusion.cli.outputs import discard_open
from iscr_fusion.cli.parser import build_parser
from iscr_fusion.conventions import DEFAULT_PROPAGATION, MOTIONS, STORAGES, TUNE_METHODS
from iscr_fusion.errors import IscrFusionError


class FrozenNamespace(argparse.Namespace):
    """Parsed arguments that refuse every write: a command reads its Namespace, never changes it."""

    def __setattr__(self, name: str, value: object) -> None:
        raise AssertionError(f"a command wrote args.{name} = {value!r}")

    def __delattr__(self, name: str) -> None:
        raise AssertionError(f"a command deleted args.{name}")


def frozen(argv: list[str]) -> FrozenNamespace:
    ns = FrozenNamespace()
    ns.__dict__.update(vars(build_parser().parse_args(argv)))  # filled past __setattr__, once
    return ns


def run_frozen(argv: list[str]) -> int:
    """``args.func(args)`` on a :class:`FrozenNamespace` (errors as ``main`` turns them into a status);
    the Namespace's values must also be unchanged afterwards (no write through ``vars(args)``)."""
    args = frozen(argv)
    before = copy.deepcopy(dict(vars(args)))
    try:
        status = int(args.func(args) or 0)
    except IscrFusionError:
        status = 2
    finally:
        discard_open()
    assert dict(vars(args)) == before, argv
    return status


def tree(root: Path) -> dict[str, str]:
    """Every entry under ``root`` -> a hash of its bytes (folders: ``dir``)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = "fifo" if not os.path.isfile(p) else \
                hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


def test_the_choices_are_the_conventions_names():
    assert MOTION_CHOICES == MOTIONS and STORAGE_CHOICES == STORAGES
    assert DEFAULT_PROPAGATION in PROPAGATION_CHOICES
    from iscr_fusion.cli.commands.tune import METHOD_CHOICES
    assert METHOD_CHOICES == TUNE_METHODS
    from iscr_fusion.cli.commands.export import FORMAT_CHOICES
    from iscr_fusion.conventions import EXPORT_FORMATS
    assert FORMAT_CHOICES == EXPORT_FORMATS
    assert one_of("unscented", PROPAGATION_CHOICES, "--propagation") == "unscented"
    with pytest.raises(ValueError, match="--motion must be one of random_walk, constant_velocity, not 'jump'"):
        one_of("jump", MOTION_CHOICES, "--motion")


def test_output_options_are_frozen_and_built_once():
    args = build_parser().parse_args(["track", "b", "--robot", ROBOT, "--out", "e.bag", "--propagation", "unscented"])
    opts = OutputOptions.from_args(args)
    assert (opts.out, opts.storage, opts.propagation, opts.quiet) == (Path("e.bag"), "ros1", "unscented", False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.out = None  # type: ignore[misc]
    other = opts.elsewhere(Path("d/b.bag"))
    assert (other.out, other.quiet, opts.out, opts.quiet) == (Path("d/b.bag"), True, Path("e.bag"), False)
    assert not hasattr(opts, "_outputs") and not hasattr(opts, "outputs")  # check() returns the OutputSet


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    """Two recordings ``a`` and ``b`` and the estimate bags ``t`` (EKF) and ``s`` (smoother) of ``a``."""
    root = tmp_path_factory.mktemp("frozen")
    for name in ("a", "b"):
        assert main(["simulate", "--robot", ROBOT, "--out", str(root / name), "--duration", "1", "--rate", "10",
                     "--seed", "1" if name == "a" else "2", "--quiet"]) == 0
    for cmd, name in (("track", "t"), ("smooth", "s")):
        assert main([cmd, str(root / "a"), "--robot", ROBOT, "--out", str(root / name), "--quiet"]) == 0
    return root


RUNS = {  # every command, and each of its paths: one recording, several, streamed and held, live, refused
    "track": (["track", "{a}", "--robot", ROBOT, "--out", "{out}/t", "--quiet"], 0),
    "track_held": (["track", "{a}", "--robot", ROBOT, "--out", "{out}/t", "--rrd", "{out}/t.rrd", "--motion",
                    "constant_velocity", "--quiet"], 0),
    "track_tune": (["track", "{a}", "--robot", ROBOT, "--out", "{out}/t", "--tune", "--tune-params", "sensors",
                    "--quiet"], 0),
    "track_several": (["track", "{a}", "{b}", "--robot", ROBOT, "--out-dir", "{out}/many", "--quiet"], 0),
    "track_udp": (["track", "--udp", "127.0.0.1:0", "--robot", ROBOT, "--idle-timeout", "0.2", "--out", "{out}/live",
                   "--quiet"], 0),
    "track_udp_held": (["track", "--udp", "127.0.0.1:0", "--robot", ROBOT, "--idle-timeout", "0.2", "--out",
                        "{out}/live", "--rrd", "{out}/live.rrd", "--quiet"], 0),
    "smooth": (["smooth", "{a}", "--robot", ROBOT, "--out", "{out}/s", "--robust", "huber", "--quiet"], 0),
    "smooth_window": (["smooth", "{a}", "--robot", ROBOT, "--out", "{out}/s", "--window", "0.5", "--quiet"], 0),
    "static": (["static", "{a}", "--robot", ROBOT, "--out", "{out}/st", "--quiet"], 0),
    "evaluate": (["evaluate", "{t}", "--truth", "{a}", "--plots", "{out}/plots"], 0),
    "evaluate_several": (["evaluate", "{t}", "{s}", "--truth", "{a}", "--json"], 0),
    "simulate": (["simulate", "--out", "{out}/sim", "--duration", "0.5", "--rate", "10", "--quiet"], 0),
    "tune": (["tune", "{a}", "--robot", ROBOT, "--out", "{out}/tuned.yaml", "--params", "sensors", "--quiet"], 0),
    "urdf": (["urdf", "--robot", ROBOT, "--out", "{out}/r.urdf"], 0),
    "analyze": (["analyze", "--robot", ROBOT, "--samples", "2"], 0),
    "summary": (["summary", "--robot", ROBOT], 0),
    "design": (["design", "--robot", ROBOT, "--out", "{out}/d.yaml", "--shapes", "1", "--starts", "1", "--quiet"], 0),
    "demo": (["demo", "--out", ROBOT], 2),
    "ros_play": (["ros-play", "{out}/missing"], 2),
    "ros": (["ros", "--robot", "{out}/missing.yaml"], 2),
    "export": (["export", "{t}", "--format", "csv", "--out", "{out}/t.csv"], 0),
    "prior": (["prior", "--robot", "{out}/missing.yaml", "--out", "{out}/p.yaml"], 2),
}


def test_every_command_is_covered():
    assert {argv[0] for argv, _ in RUNS.values()} == {c.__name__.rsplit(".", 1)[1].replace("_", "-")
                                                      for c in COMMANDS}


@pytest.mark.parametrize("case", sorted(RUNS))
def test_no_command_writes_into_its_namespace(case, recs, tmp_path, capsys):
    """The command runs on arguments that raise on any write (and whose values are unchanged after)."""
    argv, status = RUNS[case]
    where = {"a": recs / "a", "b": recs / "b", "t": recs / "t", "s": recs / "s", "out": tmp_path}
    assert run_frozen([a.format(**where) for a in argv]) == status
    printed = capsys.readouterr().out
    if case == "evaluate":
        assert f"wrote {tmp_path / 'plots'}" in printed
    if case in ("track_several", "evaluate_several"):
        assert "2 of 2 inputs done" in printed or '"status": "ok"' in printed


ROBOT_TEXT = Path(ROBOT).read_text()


def _inputs(tmp_path: Path) -> Path:
    """A workspace: a robot description, a recording, a folder and a FIFO."""
    (tmp_path / "r.yaml").write_text(ROBOT_TEXT)
    assert main(["simulate", "--robot", str(tmp_path / "r.yaml"), "--out", str(tmp_path / "rec"), "--duration", "1",
                 "--rate", "10", "--quiet"]) == 0
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "keep.txt").write_text("mine")
    (tmp_path / "shots.png").mkdir()
    os.mkfifo(tmp_path / "fifo")
    return tmp_path


BAD = {
    "tune_robot_is_a_fifo": (["tune", "rec", "--robot", "fifo", "--out", "o.yaml"], r"fifo: the robot description is a FIFO"),
    "tune_out_inside_the_bag": (["tune", "rec", "--robot", "r.yaml", "--out", "rec/o.yaml"],
                                r"rec/o.yaml: --out lies inside the input bag \(rec\)"),
    "tune_out_is_the_robot": (["tune", "rec", "--robot", "r.yaml", "--out", "r.yaml", "--force"],
                              r"r.yaml: --out would replace the robot description"),
    "tune_bag_missing": (["tune", "nothing", "--robot", "r.yaml", "--out", "o.yaml"],
                         r"nothing: cannot read input bag \(no such file or directory\)"),
    "design_plot_is_out": (["design", "--robot", "r.yaml", "--out", "d.png", "--plot", "d.png"],
                           r"d.png: --plot and --out name the same path"),
    "design_out_in_a_missing_folder": (["design", "--robot", "r.yaml", "--out", "nowhere/d.yaml"],
                                       r"nowhere: cannot write --out there \(no such directory\)"),
    "design_scenario_is_a_fifo": (["design", "--robot", "r.yaml", "--out", "d.yaml", "--workspace", "fifo"],
                                  r"fifo: the scenario is a FIFO"),
    "design_plot_replaces_a_folder": (["design", "--robot", "r.yaml", "--out", "d.yaml", "--plot", "shots.png",
                                       "--force"], r"shots.png: is a folder that is not an earlier iscr-fusion output"),
    "urdf_out_is_the_robot": (["urdf", "--robot", "r.yaml", "--out", "r.yaml", "--force"],
                              r"r.yaml: --out would replace the robot description"),
    "urdf_out_is_a_folder": (["urdf", "--robot", "r.yaml", "--out", "folder", "--force"],
                             r"folder: is a folder that is not an earlier iscr-fusion output"),
    "urdf_robot_is_a_folder": (["urdf", "--robot", "folder", "--out", "o.urdf"],
                               r"folder: the robot description is a directory, not a file"),
}


@pytest.fixture(scope="module")
def workspace_dir(tmp_path_factory):
    return _inputs(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize("case", sorted(BAD))
def test_tune_design_urdf_refuse_bad_input_in_the_preflight(case, workspace_dir, capsys, monkeypatch):
    """One line on stderr, exit status 2, every input unchanged and nothing written (no output, no
    staging folder), before any work."""
    import re
    argv, message = BAD[case]
    monkeypatch.chdir(workspace_dir)
    before = tree(workspace_dir)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"iscr-fusion {argv[0]}: error: "), err
    assert re.search(message, err), err
    assert tree(workspace_dir) == before


def _subcommands() -> list[str]:
    return sorted(c.__name__.rsplit(".", 1)[1].replace("_", "-") for c in COMMANDS)


REQUIRED = {"track": ["BAG", "--out", "o"], "smooth": ["BAG", "--out", "o"], "static": ["BAG", "--out", "o"],
            "tune": ["BAG", "--out", "o.yaml"], "evaluate": ["BAG"], "simulate": ["--out", "o"],
            "design": ["--out", "o.yaml"], "prior": ["--out", "o.yaml"], "urdf": ["--out", "o.urdf"], "ros-play": ["BAG"], "demo": ["--out", "o"]}
"""What each command needs besides ``--robot`` (``BAG``: a recording)."""


NO_ROBOT = {"export": (["missing.bag", "--format", "tum", "--out", "o.tum"], "missing.bag", "estimate bag")}
"""Commands without ``--robot``: their arguments with an input that is not there, and its role."""


@pytest.mark.parametrize("command", _subcommands())
def test_every_command_goes_through_the_one_preflight(command, recs, tmp_path, monkeypatch, capsys):
    """A robot description (or, for a command without one, an input) that is not there: the
    pre-flight's own line, exit status 2, nothing written -- from every command, before it reads
    anything else."""
    monkeypatch.chdir(tmp_path)
    if command in NO_ROBOT:
        args, missing, role = NO_ROBOT[command]
        argv = [command, *args]
    else:
        argv = [command, *[str(recs / "a") if a == "BAG" else a for a in REQUIRED.get(command, [])],
                "--robot", "missing.yaml"]
        missing, role = "missing.yaml", "robot description"
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"iscr-fusion {command}: error: {missing}: cannot read {role} " \
                  "(no such file or directory)\n", err
    assert list(tmp_path.iterdir()) == []
