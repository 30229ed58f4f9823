"""Edited descriptions keep every other byte; invalid edits and unsafe outputs are refused."""
from __future__ import annotations

import difflib

import pytest

from helpers import ROBOTS
from iscr_fusion.errors import OutputError, RobotDescriptionError
from iscr_fusion.io.descriptions import element, flow_list, number, sensor, write_edited
from iscr_fusion.kinematics.robot import Robot


def changed_lines(a: str, b: str) -> list[str]:
    return [ln for ln in difflib.ndiff(a.splitlines(), b.splitlines()) if ln[:2] in ("- ", "+ ")]


def test_only_the_edited_values_change(tmp_path):
    src = ROBOTS / "iscr.yaml"

    def edit(doc):
        element(doc, "seg1")["process_sigma"] = flow_list([0.123456789, 3.0, 1.0])
        sensor(doc, "seg2/s3")["sigma"] = number(1.5e-4)
        element(doc, "j2")["process_sigma"] = number(0.25)
    write_edited(src, tmp_path / "out.yaml", edit)
    before, after = src.read_text(), (tmp_path / "out.yaml").read_text()
    diff = changed_lines(before, after)
    assert len(diff) == 6, diff  # three lines out, three in: comments, order and flow style kept
    robot = Robot.from_yaml(tmp_path / "out.yaml")
    assert robot.segment("seg1").process_sigma[0] == 0.123457
    assert robot.segment("seg2").strings.sigmas[2] == 1.5e-4
    assert robot.element("j2").process_sigma == 0.25


def test_header_refusals_and_atomicity(tmp_path):
    src = ROBOTS / "iscr.yaml"
    out = tmp_path / "o.yaml"
    write_edited(src, out, lambda d: None, header="made by a test\n\nsecond line")
    text = out.read_text()
    assert text.startswith("# made by a test\n#\n# second line\n") and text.endswith(src.read_text())
    with pytest.raises(OutputError, match="exists already"):
        write_edited(src, out, lambda d: None)
    write_edited(src, out, lambda d: None, force=True)
    with pytest.raises(OutputError, match="replace the input"):
        write_edited(out, out, lambda d: None, force=True)
    with pytest.raises(OutputError, match="not a regular file"):
        write_edited(src, tmp_path, lambda d: None, force=True)
    with pytest.raises(OutputError, match="no such directory"):
        write_edited(src, tmp_path / "missing" / "o.yaml", lambda d: None)
    with pytest.raises(RobotDescriptionError, match="sigma"):
        write_edited(src, tmp_path / "bad.yaml", lambda d: sensor(d, "seg1/s1").__setitem__("sigma", -1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.yaml"]  # nothing half-written
