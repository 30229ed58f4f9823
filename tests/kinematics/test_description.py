"""Robot YAML validation: each invalid field gives one readable message naming the field."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from helpers import ROBOTS
from iscr_fusion.kinematics.description import RobotDescriptionError
from iscr_fusion.kinematics.robot import Robot

BASE = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())


def broken(edit) -> dict:
    d = copy.deepcopy(BASE)
    edit(d)
    return d


CASES = [
    ("unknown top key", lambda d: d.update(colour="red"), "colour: unknown key"),
    ("unknown joint key", lambda d: d["chain"][0].update(axsi=[0, 0, 1]), "chain[0] (j1).axsi: unknown key"),
    ("unknown string key", lambda d: d["chain"][3]["strings"][0].update(radus=0.01),
     "chain[3] (seg1).strings[0] (seg1/s1).radus: unknown key"),
    ("negative length", lambda d: d["chain"][3].update(length=-0.2), "chain[3] (seg1).length: must be > 0"),
    ("modes < 0", lambda d: d["chain"][3].update(modes=[3, -1, 1]), "chain[3] (seg1).modes: mode counts must be >= 0"),
    ("modes not ints", lambda d: d["chain"][3].update(modes=[3, 1.5, 1]), "chain[3] (seg1).modes: must be a list of 3 integers"),
    ("unknown routing", lambda d: d["chain"][3]["strings"][1].update(routing="spiral"),
     "chain[3] (seg1).strings[1] (seg1/s2).routing: unknown routing 'spiral'"),
    ("missing sigma", lambda d: d["chain"][3]["strings"][2].pop("sigma"),
     "chain[3] (seg1).strings[2] (seg1/s3).sigma: missing"),
    ("missing encoder sigma", lambda d: d["chain"][1].pop("encoder_sigma"), "chain[1] (j2).encoder_sigma: missing"),
    ("duplicate names", lambda d: d["chain"][4]["strings"][0].update(name="seg1/s1"),
     "chain[4] (seg2).strings[0].name: duplicate name 'seg1/s1'"),
    ("duplicate element", lambda d: d["chain"][1].update(name="j1"), "chain[1].name: duplicate name 'j1'"),
    ("end beyond length", lambda d: d["chain"][3]["strings"][0].update(end=0.3),
     "chain[3] (seg1).strings[0] (seg1/s1).end: must be <= the segment length"),
    ("helix without turns", lambda d: d["chain"][3]["strings"][1].pop("turns"),
     "chain[3] (seg1).strings[1] (seg1/s2).turns: missing"),
    ("bad type", lambda d: d["chain"][0].update(type="prismatic"), "chain[0].type: must be 'revolute' or 'continuum'"),
    ("bad origin", lambda d: d["chain"][0].update(origin=[0, 0, 1]), "chain[0] (j1).origin: must be a list of 6"),
    ("bad sigma type", lambda d: d["chain"][3]["tendons"][0].update(sigma="small"),
     "chain[3] (seg1).tendons[0] (seg1/t1).sigma: must be a finite number"),
    ("bias on a string", lambda d: d["chain"][3]["strings"][0].update(bias_sigma=0.001),
     "chain[3] (seg1).strings[0] (seg1/s1).bias_sigma: unknown key"),
    ("table without table", lambda d: d["chain"][3]["strings"][0].update(routing="table", radius=None) or
     d["chain"][3]["strings"][0].pop("radius") or d["chain"][3]["strings"][0].pop("phase_deg"),
     "chain[3] (seg1).strings[0] (seg1/s1).table: missing"),
    ("empty chain", lambda d: d.update(chain=[]), "chain: missing or empty"),
    ("bad topic", lambda d: d.update(topics={"strings": "iscr"}), "topics.strings: must be a topic name"),
]


@pytest.mark.parametrize("label,edit,message", CASES, ids=[c[0] for c in CASES])
def test_invalid_field_is_named(label, edit, message):
    with pytest.raises(RobotDescriptionError) as info:
        Robot.from_dict(broken(edit))
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_from_yaml_errors_name_the_file(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("chain: [\n")
    with pytest.raises(RobotDescriptionError, match=r"r\.yaml: not valid YAML"):
        Robot.from_yaml(p)
    with pytest.raises(RobotDescriptionError, match="cannot read"):
        Robot.from_yaml(tmp_path / "missing.yaml")
    p.write_text(yaml.safe_dump(broken(lambda d: d["chain"][3].update(length=0))))
    with pytest.raises(RobotDescriptionError, match=r"r\.yaml: chain\[3\] \(seg1\)\.length"):
        Robot.from_yaml(p)


def test_state_layout(iscr, single):
    assert iscr.state_size == 3 + 5 + 5
    assert iscr.state_names[:4] == ["j1", "j2", "j3", "seg1/cx0"]
    assert iscr.state_names[-1] == "seg2/cz0"
    assert iscr.slices["seg2"] == slice(8, 13)
    assert iscr.segment("seg1").strings.names == ["seg1/s1", "seg1/s2", "seg1/s3", "seg1/s4"]
    assert len(iscr.segment("seg2").tendons) == 4
    assert single.state_size == 7 and len(single.segment("seg1").strings) == 8
    assert iscr.prior_sigma.shape == (13,) and np.all(iscr.prior_sigma > 0)
    with pytest.raises(KeyError):
        iscr.segment("seg9")


def test_table_routing_from_yaml():
    d = broken(lambda d: d["chain"][3]["strings"].__setitem__(0, {
        "name": "seg1/s1", "routing": "table", "sigma": 1e-4,
        "table": {"s": [0.0, 0.1, 0.25], "rx": [0.01, 0.011, 0.012], "ry": [0.0, 0.001, 0.0]}}))
    r = Robot.from_dict(d)
    assert r.segment("seg1").strings.paths[0].routing.kind == "table"


def test_axial_strain_keys():
    """``axial_strain_sigma`` puts a segment's strain in the estimation state; its process rate
    defaults, needs the prior, and both are bounded."""
    from iscr_fusion.estimation.models import StateLayout
    base = Robot.from_yaml(ROBOTS / "iscr.yaml").description
    d = copy.deepcopy(base)
    d["chain"][3].pop("axial_strain_process_sigma")
    r = Robot.from_dict(d)
    assert r.segment("seg1").axial_strain_process_sigma == 1e-4 and r.segment("seg1").axial_strain_sigma == 5e-4
    assert StateLayout(r).names[-2:] == ["seg1/strain", "seg2/strain"]
    for key, value in (("axial_strain_sigma", 0.0), ("axial_strain_sigma", 2.0), ("axial_strain_process_sigma", -1.0)):
        d = copy.deepcopy(base)
        d["chain"][3][key] = value
        with pytest.raises(RobotDescriptionError, match=key):
            Robot.from_dict(d)
    d = copy.deepcopy(base)
    d["chain"][3].pop("axial_strain_sigma")
    with pytest.raises(RobotDescriptionError, match="needs axial_strain_sigma"):
        Robot.from_dict(d)
    d["chain"][3].pop("axial_strain_process_sigma")
    assert "seg1/strain" not in StateLayout(Robot.from_dict(d)).names
