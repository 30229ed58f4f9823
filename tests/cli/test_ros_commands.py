"""``iscr-fusion urdf``, and the flags of ``ros`` / ``ros-play`` (the ROS side itself: tests/ros)."""
from __future__ import annotations

import argparse
import dataclasses

import pytest

from helpers import ROBOT
from iscr_fusion.cli import build_parser, main
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.kinematics.urdf import urdf_xml


def subcommand(name: str) -> argparse.ArgumentParser:
    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def test_urdf_command(tmp_path, capsys):
    out = tmp_path / "robot.urdf"
    assert main(["urdf", "--robot", ROBOT, "--out", str(out)]) == 0
    assert out.read_text() == urdf_xml(Robot.from_yaml(ROBOT))
    assert "47 links, 3 revolute and 42 floating joints" in capsys.readouterr().out
    assert main(["urdf", "--robot", ROBOT, "--out", str(out), "--disks", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists already (use --force" in err
    assert main(["urdf", "--robot", ROBOT, "--out", str(out), "--disks", "5", "--force"]) == 0
    assert out.read_text() == urdf_xml(Robot.from_yaml(ROBOT), 5)
    assert main(["urdf", "--out", str(tmp_path / "default.urdf")]) == 0  # the shipped robot by default
    capsys.readouterr()
    assert main(["urdf", "--robot", ROBOT, "--out", str(tmp_path / "x.urdf"), "--disks", "1"]) == 2
    assert "disks per segment must be an integer >= 2" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nchain: []\n")
    assert main(["urdf", "--robot", str(bad), "--out", str(tmp_path / "y.urdf")]) == 2
    assert "chain: missing or empty" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "default.urdf", "robot.urdf"]


def test_every_node_setting_is_a_flag_of_ros():
    """The ROS parameters (NodeConfig fields) mirror the flags of ``iscr-fusion ros``."""
    from iscr_fusion.ros.config import NodeConfig
    options = {o for a in subcommand("ros")._actions for o in a.option_strings}
    for f in dataclasses.fields(NodeConfig):
        flag = "--no-markers" if f.name == "markers" else "--" + f.name.replace("_", "-")
        assert flag in options, f.name
    for flag in ("--rrd", "--connect", "--spawn", "--ros-args"):
        assert flag in options
    args = build_parser().parse_args(["ros", "--robot", ROBOT, "--reorder", "0.05", "--ros-args", "-p", "gate:=0.99"])
    assert args.reorder == 0.05 and args.ros_args == ["-p", "gate:=0.99"]
    defaults = build_parser().parse_args(["ros"])
    for f in dataclasses.fields(NodeConfig):
        if f.name not in ("robot", "markers"):
            assert getattr(defaults, f.name) == f.default, f.name
    assert not defaults.no_markers


def test_ros_play_flags_and_bad_input(tmp_path, capsys):
    options = {o for a in subcommand("ros-play")._actions for o in a.option_strings}
    assert {"--rate", "--robot", "--wait", "--qos-reliability", "--qos-depth", "--ros-args"} <= options
    pytest.importorskip("rclpy")
    assert main(["ros-play", str(tmp_path / "missing")]) == 2
    assert "missing: cannot read input bag (no such file or directory)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse refuses it: one line, exit 2
        main(["ros-play", str(tmp_path / "missing"), "--rate", "-1"])
    assert exc.value.code == 2
    assert "argument --rate: must be from 0" in capsys.readouterr().err


@pytest.mark.parametrize("lag, ok", [(0.0, True), (0.2, True), (60.0, True), (-0.1, False), (60.5, False),
                                     (float("nan"), False), ("0.2", False)])
def test_the_lag_parameter_is_checked(lag, ok):
    """``lag`` (``--lag``, ROS parameter ``lag``): 0 (no smoother) to 60 s; anything else is one line."""
    from iscr_fusion.errors import IscrFusionError
    from iscr_fusion.ros.config import NodeConfig
    c = NodeConfig(robot=ROBOT, lag=lag)
    if ok:
        assert c.checked().lag == lag
    else:
        with pytest.raises(IscrFusionError, match="parameter lag"):
            c.checked()
