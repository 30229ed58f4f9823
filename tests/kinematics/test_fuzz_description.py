"""Fuzzed robot descriptions (hypothesis): the shipped robot with fields replaced, deleted, added or
multiplied, and raw YAML text.  Each gives a working robot (its tip, backbone, readings and one
EKF update are computed) or one ``RobotDescriptionError``; never a traceback, a hang or an
allocation past the bounds of ``fuzzing.bounded``."""
from __future__ import annotations

import copy

import numpy as np
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FAST, Tally, bounded_message, drive, fuzz_each, yaml_mutations
from helpers import ROBOTS
from iscr_fusion.estimation.models import SensorSuite, StateLayout
from iscr_fusion.estimation.tracker import Tracker
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.kinematics.robot import Robot

BASE = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
SINGLE = yaml.safe_load((ROBOTS / "single_segment.yaml").read_text())

NASTY = st.sampled_from([0, -1, 1, 2, 0.5, -0.5, 1e-320, 1e-9, 1e9, 1e300, -1e300, 1e308, 10**400, -10**400,
                         float("nan"), float("inf"), -float("inf"), True, False, None, "", "x", "seg1", "\n\x00",
                         "/iscr/strings", "/joint_states", "helical", "table", "parallel", "continuum", "revolute",
                         [], {}, [0, 0, 1], [1e300, 0, 0], [0] * 6, [1, 2, 3, 4, 5, 6], [3, 3, 1], [0, 0, 0],
                         [16, 16, 16], [17, 0, 0], [200, 200, 200], {"s": [0, 1], "rx": [0, 0], "ry": [0, 0]},
                         {"s": [0, 0.1, 0.25], "rx": [0.01, 0.02, 0.01], "ry": [0, 0.01, 0]}])
VALUES = st.one_of(NASTY, st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70),
                   st.text(max_size=12), st.lists(st.floats(-1e3, 1e3), max_size=7))
KEYS = st.sampled_from(["name", "type", "length", "modes", "radius", "turns", "phase_deg", "end", "sigma",
                        "table", "routing", "strings", "tendons", "axis", "origin", "encoder_sigma", "prior_sigma",
                        "process_sigma", "bias_sigma", "stiffness", "magnus_order", "magnus_steps",
                        "quadrature_order", "topics", "chain", "base_frame", "unknown_key"])


def nodes(d, out=None):
    """Every (container, key) of a nested description."""
    out = [] if out is None else out
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else []
    for k, v in items:
        out.append((d, k))
        nodes(v, out)
    return out


@st.composite
def descriptions(draw):
    d = copy.deepcopy(draw(st.sampled_from([BASE, SINGLE])))
    for _ in range(draw(st.integers(1, 4))):
        container, key = draw(st.sampled_from(nodes(d)))
        action = draw(st.sampled_from(["replace", "replace", "delete", "add", "multiply"]))
        if action == "replace":
            container[key] = copy.deepcopy(draw(VALUES))
        elif action == "delete":
            del container[key]
        elif action == "add" and isinstance(container, dict):
            container[draw(KEYS)] = copy.deepcopy(draw(VALUES))
        elif action == "multiply" and isinstance(container, list):  # many elements, many sensors
            container.extend(copy.deepcopy(container[key]) for _ in range(draw(st.sampled_from([1, 40, 200]))))
    return d


def exercise(d) -> None:
    robot = Robot.from_dict(d)
    x = robot.zero_state() + 0.01
    assert np.all(np.isfinite(robot.tip(x)))
    robot.backbone(x, 5)
    z = SensorSuite(StateLayout(robot)).predict(x)
    tr = Tracker(robot)
    tr.fuse(Measurement(0, "strings", {n: v + 1e-4 for n, v in z.items() if n in set(robot.string_names)}))
    tr.fuse(Measurement(20_000_000, "joints", {n: v for n, v in z.items() if n not in set(robot.string_names)}))


def fuzz_descriptions(cfg, name):
    return fuzz_each(cfg, name, descriptions(), exercise)


def test_fuzzed_descriptions_give_a_robot_or_one_error():
    fuzz_descriptions(FAST, "robot descriptions")


def fuzz_text(cfg, name, tmp_path):
    tally = Tally(name)
    text = (ROBOTS / "iscr.yaml").read_text()

    @cfg
    @given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode),
                     st.tuples(st.integers(0, len(text)), st.binary(max_size=8)).map(
                         lambda c: (text[:c[0]]).encode() + c[1] + text[c[0]:].encode())))
    def check(data):
        p = tmp_path / "r.yaml"
        p.write_bytes(data)
        tally.run(lambda: Robot.from_yaml(p))

    return drive(tally, check)


def test_fuzzed_yaml_text_gives_a_robot_or_one_error(tmp_path):
    fuzz_text(FAST, "robot description text", tmp_path)


def fuzz_yaml_edits(cfg, name, tmp_path):
    """Descriptions with duplicate keys, tabs, nested aliases, merges, long scalars, CRLF: a robot
    or one bounded error line, never a traceback, never gigabytes."""
    tally = Tally(name)

    @cfg
    @given(yaml_mutations((ROBOTS / "iscr.yaml").read_text()))
    def check(text):
        p = tmp_path / "r.yaml"
        p.write_bytes(text.encode())
        tally.run(bounded_message(lambda: Robot.from_yaml(p)))

    return drive(tally, check)


def test_fuzzed_yaml_edits_give_a_robot_or_one_bounded_error(tmp_path):
    fuzz_yaml_edits(FAST, "robot description YAML edits", tmp_path)
