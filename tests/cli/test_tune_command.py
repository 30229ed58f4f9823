"""``iscr-fusion tune`` end to end: the tuned description keeps every other line, refusals, JSON,
``track --tune`` / ``smooth --tune``."""
from __future__ import annotations

import difflib
import json

import pytest

from helpers import ROBOT, ROBOTS
from iscr_fusion.cli import main
from iscr_fusion.estimation.tuning.result import Status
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
    assert "--out would replace the robot description" in capsys.readouterr().err
    assert main(["tune", str(bag), "--robot", ROBOT, "--out", str(out), "--force", "--json",
                 "--params", "sensors"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert {p["kind"] for p in d["parameters"]} == {"sensors"} and d["motion"] == d["motion_before"]
    assert {Status(p["status"]) for p in d["parameters"]} <= set(Status)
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


def test_every_status_round_trips_through_the_json_and_reads_in_the_summary():
    """``to_json`` and ``format_result`` (the words live in the command line): each parameter's
    status is its Enum's value and reads back as that Enum, its note says why; the notes that name
    flags are the command line's."""
    import numpy as np

    from iscr_fusion.cli.tuning import format_result, parameter_note, to_json
    from iscr_fusion.estimation.tuning.parameters import NoiseParameter
    from iscr_fusion.estimation.tuning.result import MotionFit, ParameterResult, Reason, Status, TuneResult
    robot = Robot.from_yaml(ROBOT)
    params = [ParameterResult(NoiseParameter(f"p {r.value}", "process", "seg1", -1, np.array([0]), -1,
                                             np.array([0.5]), "rad/sqrt(s)", "process_sigma", ("seg1",)),
                              1.0 if r in (Reason.FLAT, Reason.NO_READINGS, Reason.NOT_ESTIMATED) else 2.0,
                              np.inf if r in (Reason.NO_READINGS, Reason.NOT_ESTIMATED) else 0.1, r,
                              "readings of seg1 tendons" if r is Reason.NO_READINGS else "")
              for r in Reason]
    res = TuneResult(robot=robot, tuned_robot=robot, edits=[], motion_before="random_walk", motion="random_walk",
                     motion_tuned=False, tendon_bias=False, method="em", params=params,
                     fits={"random_walk": MotionFit("random_walk", 1.0, 2.0, np.zeros(len(params)), 2, 9)},
                     loglik_before=1.0, loglik_after=2.0, group_names=["encoders"], nis_before=np.array([0.5]),
                     nis_after=np.array([1.0]), dof=np.array([100]), readings=100, rejected=3, rejected_hand_set=5,
                     weak=[], elapsed_s=0.5)
    d = json.loads(to_json(res, ["pinned: nothing"]))
    assert [Status(p["status"]) for p in d["parameters"]] == [pr.status for pr in params]
    assert [p["note"] for p in d["parameters"]] == [parameter_note(pr) for pr in params]
    assert d["method"] == "em" and d["parameters"][1]["relative_std"] == 0.1 and d["parameters"][-1]["relative_std"] is None
    assert d["notes"] == ["the motion model was not tuned (add motion to --params to compare both)",
                          "the gate rejected 5 readings at the hand-set noise and 3 at the tuned noise; both "
                          "likelihoods are over the latter's readings", "pinned: nothing"]
    notes = {pr.reason: parameter_note(pr) for pr in params}
    assert notes[Reason.FIT] == "" and notes[Reason.NO_READINGS] == "no readings of seg1 tendons; left unchanged"
    assert "--tendon-bias" in notes[Reason.NOT_ESTIMATED] and notes[Reason.ABOVE_BOUND] == "the recording asks for more than x1000"
    assert len(set(notes.values())) == len(Reason)
    text = format_result(res, ["pinned: nothing"])
    for pr in params:
        assert f"{pr.status.value}: {parameter_note(pr)}" in text if parameter_note(pr) else f"  {pr.status.value}" in text
    assert text.splitlines()[-1] == "  note: pinned: nothing"
