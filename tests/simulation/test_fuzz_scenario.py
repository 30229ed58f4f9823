"""Fuzzed scenario files (hypothesis): the shipped scenarios with fields replaced, deleted, added or
multiplied, and raw text.  Each gives a scenario whose profiles evaluate to finite loads and
motions (and a short modal simulation that follows them) or one ``ScenarioError``; never a
traceback, a hang or an allocation past the bounds of ``fuzzing.bounded``."""
from __future__ import annotations

import copy

import numpy as np
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FAST, Tally, bounded_message, drive, fuzz_each, yaml_mutations
from helpers import ROBOT, SCENARIOS
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.scenario import Scenario
from iscr_fusion.simulation.simulate import simulate

BASES = [yaml.safe_load((SCENARIOS / f"{n}.yaml").read_text()) for n in ("tip_load", "contact_pushes",
                                                                        "unloaded_motion")]
NASTY = st.sampled_from([0, -1, 1, 0.5, 1e-300, 1e6, 1e7, 1e300, -1e300, 10**400, float("nan"), float("inf"), True,
                         None, "", "x", "*", "j*", "\n", [], {}, [0, 0, 1], [1e300, 0, 0], [1, 2], [0] * 3,
                         {"type": "sine", "amplitude": 1, "period": 2}, {"type": "pulse", "start": 1, "end": 0},
                         {"type": "pushes", "times": [0, 1], "duration": 0.5, "value": 1},
                         {"type": "pushes", "times": list(range(20000)), "duration": 1, "value": 1},
                         {"type": "constant", "value": [0, 0, 1]}, {"type": "nope"}])
VALUES = st.one_of(NASTY, st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70),
                   st.text(max_size=10))
KEYS = st.sampled_from(["name", "duration", "joints", "tendons", "tip_force", "tip_moment", "type", "value",
                        "mean", "amplitude", "period", "phase_deg", "start", "end", "ramp", "times", "j1", "*/t1"])


def nodes(d, out=None):
    out = [] if out is None else out
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else []
    for k, v in items:
        out.append((d, k))
        nodes(v, out)
    return out


@st.composite
def scenarios(draw):
    d = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.integers(1, 4))):
        found = nodes(d)
        if not found:
            break
        container, key = draw(st.sampled_from(found))
        action = draw(st.sampled_from(["replace", "replace", "delete", "add", "multiply"]))
        if action == "replace":
            container[key] = copy.deepcopy(draw(VALUES))
        elif action == "delete":
            del container[key]
        elif action == "add" and isinstance(container, dict):
            container[draw(KEYS)] = copy.deepcopy(draw(VALUES))
        elif action == "multiply" and isinstance(container, list):
            container.extend(copy.deepcopy(container[key]) for _ in range(draw(st.sampled_from([1, 50, 300]))))
    return d


ROBOT_ = Robot.from_yaml(ROBOT)


def exercise(d) -> None:
    sc = Scenario.from_dict(d, "fuzzed.yaml")
    t = np.linspace(0.0, 30.0, 7)
    for a in (sc.joints_at([j.name for j in ROBOT_.joints], t), sc.tensions_at(ROBOT_.tendon_names, t),
              sc.force_at(t), sc.moment_at(t)):
        assert np.all(np.isfinite(a))
    sim = simulate(ROBOT_, duration=0.2, rate=20.0, scenario=sc)
    assert np.all(np.isfinite(sim.truth_tip))


def fuzz(cfg, name):
    return fuzz_each(cfg, name, scenarios(), exercise)


def test_fuzzed_scenarios_give_loads_or_one_error():
    fuzz(FAST, "scenarios")


def fuzz_text(cfg, name, tmp_path):
    tally = Tally(name)

    @cfg
    @given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
    def check(data):
        p = tmp_path / "s.yaml"
        p.write_bytes(data)
        tally.run(lambda: Scenario.from_yaml(p))

    return drive(tally, check)


def test_fuzzed_scenario_text_gives_a_scenario_or_one_error(tmp_path):
    fuzz_text(FAST, "scenario text", tmp_path)


def fuzz_yaml_edits(cfg, name, tmp_path):
    """Scenarios with duplicate keys, tabs, nested aliases, merges, long scalars, CRLF."""
    tally = Tally(name)

    @cfg
    @given(yaml_mutations((SCENARIOS / "tip_load.yaml").read_text()))
    def check(text):
        p = tmp_path / "s.yaml"
        p.write_bytes(text.encode())
        tally.run(bounded_message(lambda: Scenario.from_yaml(p)))

    return drive(tally, check)


def test_fuzzed_scenario_yaml_edits_give_a_scenario_or_one_bounded_error(tmp_path):
    fuzz_yaml_edits(FAST, "scenario YAML edits", tmp_path)
