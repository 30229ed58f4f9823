"""``iscr-fusion tune`` end to end: the tuned description keeps every other line, refusals, JSON,
``track --tune`` / ``smooth --tune``."""
from __future__ import annotations

import difflib
import json

import pytest

from helpers import ROBOT, ROBOTS
from iscr_fusion.cli import main
from iscr_fusion.kinematics.robot import Robot


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    assert main(["simulate", "--robot", ROBOT, "--out", str(d / "in"), "--duration", "4", "--rate", "10",
                 "--quiet"]) == 0
    return d / "in"


def test_tuned_description_keeps_every_other_line(bag, tmp_path, capsys):
    out = tmp_path / "tuned.yaml"
    assert main(["tune", str(bag), "--robot", ROBOT, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "log-likelihood" in text and "NIS per dof" in text and f"wrote {out}" in text and "+-1 sd" in text
    before = (ROBOTS / "iscr.yaml").read_text().splitlines()
    after = out.read_text().splitlines()
    assert after[0].startswith("# tuned by iscr-fusion tune")
    body = [ln for ln in after if not ln.startswith("# tuned")]
    changed = [ln for ln in difflib.ndiff(before, body) if ln[:2] in ("- ", "+ ")]
    keys = ("process_sigma", "sigma:", "encoder_sigma", "motion:")
    assert changed and all(any(k in ln for k in keys) for ln in changed), changed
    # every line that is not a tuned value is byte-for-byte the input's
    plain = [ln for ln in before if not any(k in ln for k in keys)]
    assert plain == [ln for ln in body if not any(k in ln for k in keys)]
    tuned = Robot.from_yaml(out)
    assert tuned.state_names == Robot.from_yaml(ROBOT).state_names
    assert (tuned.process_sigma > 0).all()
    # refuses to overwrite, to replace the input; --force replaces
    assert main(["tune", str(bag), "--robot", ROBOT, "--out", str(out), "--quiet"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["tune", str(bag), "--robot", str(out), "--out", str(out), "--force", "--quiet"]) == 2
    assert "replace the input" in capsys.readouterr().err
    assert main(["tune", str(bag), "--robot", ROBOT, "--out", str(out), "--force", "--json",
                 "--params", "sensors"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert {p["kind"] for p in d["parameters"]} == {"sensors"} and d["motion"] == d["motion_before"]
    assert all(p["after"][0] > 0 for p in d["parameters"])
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "x.yaml"), "--params", "nope"])
    assert exc.value.code == 2
    assert not (tmp_path / "x.yaml").exists()


@pytest.mark.parametrize("cmd", ["track", "smooth"])
def test_estimators_tune_first_and_say_which_noise_they_used(bag, tmp_path, cmd, capsys):
    out = tmp_path / "est"
    assert main([cmd, str(bag), "--robot", ROBOT, "--out", str(out), "--tune", "--tune-params", "process,sensors"]) == 0
    text = capsys.readouterr().out
    assert "noise: tuned on this recording" in text and "seg1 strings sigma:" in text
    assert out.exists()


def test_pin_drops_a_twist_the_strings_cannot_see(tmp_path, capsys):
    import yaml
    d = yaml.safe_load((ROBOTS / "single_segment.yaml").read_text())
    for p in d["chain"][0]["strings"]:
        if p["routing"] == "helical":
            p["routing"] = "parallel"
            del p["turns"]
    robot = tmp_path / "parallel.yaml"
    robot.write_text(yaml.safe_dump(d))
    bag = tmp_path / "rec"
    assert main(["simulate", "--robot", str(robot), "--out", str(bag), "--duration", "3", "--rate", "10",
                 "--quiet"]) == 0
    out = tmp_path / "pinned.yaml"
    assert main(["tune", str(bag), "--robot", str(robot), "--out", str(out), "--pin", "auto"]) == 0
    text = capsys.readouterr().out
    assert "weakly observable: seg1: twist u_z-dominated direction" in text and "pinned:" in text
    assert Robot.from_yaml(out).segment("seg1").modes == (3, 3, 0)
    assert main(["track", str(bag), "--robot", str(robot), "--out", str(tmp_path / "t")]) == 0
    assert "weakly observable: seg1: twist u_z-dominated" in capsys.readouterr().out  # the estimators say so too
