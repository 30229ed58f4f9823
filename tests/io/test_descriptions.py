"""Edited descriptions keep every other byte; invalid edits and unsafe outputs are refused."""
from __future__ import annotations

import difflib

import pytest

from helpers import ROBOTS
from iscr_fusion.errors import OutputError, RobotDescriptionError
from iscr_fusion.io.descriptions import element, flow_list, number, sensor, write_edited, write_edits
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


def test_typed_edits_change_only_their_values(tmp_path):
    """``write_edits`` (what ``tune`` writes): the edited values and nothing else; comments (also
    one on an edited line), flow style, key order and every other byte kept; no edits: the same file."""
    from iscr_fusion.estimation.tuning.result import DescriptionEdit as Edit
    text = (ROBOTS / "iscr.yaml").read_text()
    text = text.replace("    process_sigma: 0.5\n", "    process_sigma: 0.5      # rad/sqrt(s), hand-set\n", 1)
    src = tmp_path / "in.yaml"
    src.write_text(text)
    write_edits(src, tmp_path / "same.yaml", [])
    assert (tmp_path / "same.yaml").read_bytes() == src.read_bytes()
    edits = [Edit("j1", "process_sigma", 0.0269512345), Edit("seg1", "process_sigma", (0.123456789, 3.0, 1.0)),
             Edit("seg2/s3", "sigma", 1.5e-4), Edit("j2", "encoder_sigma", 4e-4), Edit("", "motion", "constant_velocity")]
    write_edits(src, tmp_path / "out.yaml", edits, header="tuned by a test")
    after = (tmp_path / "out.yaml").read_text()
    assert after.startswith("# tuned by a test\n")
    out = after.splitlines()[1:]
    removed = [ln[2:] for ln in difflib.ndiff(text.splitlines(), out) if ln.startswith("- ")]
    added = [ln[2:] for ln in difflib.ndiff(text.splitlines(), out) if ln.startswith("+ ")]
    assert removed == ["    process_sigma: 0.5      # rad/sqrt(s), hand-set", "    encoder_sigma: 0.0005",
                       "    process_sigma: [3.0, 3.0, 1.0]",
                       "      - {name: seg2/s3, routing: parallel, radius: 0.008, phase_deg: 180, end: 0.10, sigma: 0.0001}"]
    assert added == ["    process_sigma: 0.0269512 # rad/sqrt(s), hand-set", "    encoder_sigma: 0.0004",
                     "    process_sigma: [0.123457, 3.0, 1.0]",
                     "      - {name: seg2/s3, routing: parallel, radius: 0.008, phase_deg: 180, end: 0.10, sigma: 0.00015}",
                     "motion: constant_velocity"]
    assert sum(ln.lstrip().startswith("#") for ln in out) == sum(ln.lstrip().startswith("#") for ln in text.splitlines())
    robot = Robot.from_yaml(tmp_path / "out.yaml")
    assert robot.element("j1").process_sigma == 0.0269512 and robot.description["motion"] == "constant_velocity"
    with pytest.raises(KeyError, match="no string or tendon named 'seg9/s1'"):
        write_edits(src, tmp_path / "bad.yaml", [Edit("seg9/s1", "sigma", 1e-4)])
    assert not (tmp_path / "bad.yaml").exists()


def test_crlf_line_endings_are_kept(tmp_path):
    """An edited CRLF file is written with CRLF on every line (the header's too), never mixed."""
    from iscr_fusion.estimation.tuning.result import DescriptionEdit as Edit
    src = tmp_path / "crlf.yaml"
    src.write_bytes((ROBOTS / "iscr.yaml").read_text().replace("\n", "\r\n").encode())
    write_edits(src, tmp_path / "out.yaml", [Edit("seg2/s3", "sigma", 1.5e-4)], header="tuned\n\nby a test")
    data = (tmp_path / "out.yaml").read_bytes()
    assert data.count(b"\n") == data.count(b"\r\n") > 50 and b"sigma: 0.00015" in data
    assert Robot.from_yaml(tmp_path / "out.yaml").segment("seg2").strings.sigmas[2] == 1.5e-4
    write_edits(ROBOTS / "iscr.yaml", tmp_path / "lf.yaml", [])
    assert b"\r" not in (tmp_path / "lf.yaml").read_bytes()


def test_a_file_read_differently_by_yaml_1_1_and_1_2_is_refused(tmp_path):
    """One dialect: what ``design``/``tune`` edit must read as every other command reads it."""
    text = (ROBOTS / "iscr.yaml").read_text()
    for old, new, field in (("phase_deg: 90,", "phase_deg: 1:30,", r"chain\[3\]\.strings\[1\]\.phase_deg"),
                            ("base_frame: base", "base_frame: yes", "base_frame")):
        src = tmp_path / "in.yaml"
        src.write_text(text.replace(old, new, 1))
        with pytest.raises(RobotDescriptionError, match=field + r": YAML 1.1 \(every command\) reads"):
            write_edits(src, tmp_path / "out.yaml", [])
        assert not (tmp_path / "out.yaml").exists()
    src.write_text(text.replace("    length: 0.25\n", "    length: 0.25\n    length: 25.0\n", 1))
    with pytest.raises(RobotDescriptionError, match=r"duplicate key 'length' \(first at line \d+\)"):
        write_edits(src, tmp_path / "out.yaml", [])
