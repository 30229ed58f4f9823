"""``iscr-fusion design``: outputs, the edited description, refusals and bad bounds (one line, exit 2)."""
from __future__ import annotations

import json

import pytest

from helpers import ROBOT, ROBOTS
from iscr_fusion.cli import main
from iscr_fusion.kinematics.robot import Robot

FAST = ["--shapes", "3", "--starts", "2"]


def string_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if "/s" in ln and "name:" in ln]


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    d = tmp_path_factory.mktemp("design")
    out = d / "r.yaml"
    assert main(["design", "--robot", ROBOT, "--out", str(out), "--strings", "5", *FAST, "--quiet"]) == 0
    return out


def test_writes_the_designed_description_and_the_plot(designed):
    src = (ROBOTS / "iscr.yaml").read_text()
    text = designed.read_text()
    assert text.startswith("# Strings routed by `iscr-fusion design --robot ")
    for line in src.splitlines():
        if line not in string_lines(src):
            assert line in text, line  # every other line, comments included, as written
    robot = Robot.from_yaml(designed)
    assert [len(s.strings) for s in robot.segments] == [5, 5]
    assert robot.segment("seg1").strings.names == ["seg1/s1", "seg1/s2", "seg1/s3", "seg1/s4", "seg1/s5"]
    assert len(string_lines(text)) == 10 and all(ln.strip().startswith("- {name:") for ln in string_lines(text))
    png = designed.with_name("r_tip_std.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in designed.parent.iterdir() if "partial" in p.name]


def test_report_json_and_determinism(designed, capsys, tmp_path):
    out = tmp_path / "again.yaml"
    assert main(["design", "--robot", ROBOT, "--out", str(out), "--strings", "5", *FAST, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert out.read_text().split("\n", 1)[1] == designed.read_text().split("\n", 1)[1]  # same seed, same design
    table = rep["table"]
    assert set(table) == {"seg1", "seg2", "robot"}
    for row in table.values():
        assert row["after"]["rank"] == row["after"]["coefficients"]
        assert row["before"]["rank"] < row["before"]["coefficients"]
        after = row["after"]["tip_std_mm"]["all sensors + prior"]
        before = row["before"]["tip_std_mm"]["all sensors + prior"]
        assert after["straight"] < before["straight"] and after["bent_max"] < before["bent_max"]
    assert [s["name"] for s in rep["segments"]] == ["seg1", "seg2"]
    assert len(rep["segments"][0]["strings_after"]) == 5 and rep["plot"].endswith("again_tip_std.png")


def test_text_report_and_scenario_workspace(capsys, tmp_path):
    out = tmp_path / "w.yaml"
    assert main(["design", "--robot", ROBOT, "--out", str(out), "--strings", "5", "--workspace", "unloaded_motion",
                 "--shapes", "3", "--starts", "1", "--max-turns", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "scenario unloaded_motion, 3 samples" in text and "axial strain" in text
    assert "robot   before" in text and "10/10" in text and f"wrote {out}" in text
    assert all(abs(p.routing.turns) <= 0.5 for s in Robot.from_yaml(out).segments for p in s.strings.paths)


def test_refusals_leave_the_outputs_alone(designed, capsys, tmp_path):
    before = designed.read_text()
    assert main(["design", "--robot", ROBOT, "--out", str(designed), *FAST, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists already (use --force" in err
    assert designed.read_text() == before
    assert main(["design", "--robot", str(designed), "--out", str(designed), "--force", *FAST, "--quiet"]) == 2
    assert "--out would replace the robot description" in capsys.readouterr().err and designed.read_text() == before
    assert main(["design", "--robot", ROBOT, "--out", str(tmp_path / "x.yaml"), "--workspace", "nope", *FAST]) == 2
    assert "nope" in capsys.readouterr().err and not (tmp_path / "x.yaml").exists()


@pytest.mark.parametrize("flags,message", [
    (["--strings", "8", "--min-spacing-deg", "50"], "8 strings cannot be 50 deg apart"),
    (["--radius", "0.012", "0.01"], "radius range must be 0 < min <= max"),
    (["--min-end", "0.3"], "minimum end must be in (0, 0.25]"),
    (["--max-turns", "-1"], "--max-turns must be >= 0"),
    (["--routing", "table"], "a table routing needs a radius range"),
])
def test_bounds_that_no_routing_satisfies_are_one_line_exit_2(flags, message, capsys, tmp_path):
    out = tmp_path / "r.yaml"
    assert main(["design", "--robot", ROBOT, "--out", str(out), *FAST, *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


def test_bad_design_block_in_the_description_is_one_line_exit_2(capsys, tmp_path):
    text = (ROBOTS / "iscr.yaml").read_text().replace(
        "    prior_sigma: [10.0, 10.0, 2.0]\n", "    prior_sigma: [10.0, 10.0, 2.0]\n    design: {radius: [0.011, 0.008]}\n", 1)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert main(["design", "--robot", str(bad), "--out", str(tmp_path / "o.yaml"), *FAST]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "design.radius: must be [min, max] with min <= max" in err
    good = text.replace("{radius: [0.011, 0.008]}", "{radius: [0.008, 0.011], min_spacing_deg: 50}")
    bad.write_text(good)
    assert main(["design", "--robot", str(bad), "--out", str(tmp_path / "o.yaml"), "--strings", "8", *FAST]) == 2
    assert "seg1: 8 strings cannot be 50 deg apart" in capsys.readouterr().err
