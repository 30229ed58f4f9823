"""The demo's routing-design section: the default robot beside its designed twin, measured."""
from __future__ import annotations

from helpers import ROBOTS
from iscr_fusion.cli.demo_design import designed_twin
from iscr_fusion.resources import robot_file


def test_only_the_shipped_default_robot_has_a_designed_twin():
    assert designed_twin(robot_file()) == robot_file("iscr_designed")
    assert designed_twin(ROBOTS / "single_segment.yaml") is None


def test_design_section_measures_both_designs_side_by_side(iscr, tmp_path):
    """What ``run_demo`` appends to its summary for the default robot (its own part is tested in
    test_demo.py): the designed twin simulated with the same scenario and seed, smoothed and tracked."""
    from iscr_fusion.cli.commands.evaluate import evaluate_bags
    from iscr_fusion.cli.demo import SCENARIO
    from iscr_fusion.cli.demo_design import DemoRecording, design_section
    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.replay import run_tracker
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.io.bags import read_for_robot, write_estimates, write_simulation
    from iscr_fusion.resources import scenario_file
    from iscr_fusion.simulation.scenario import Scenario
    from iscr_fusion.simulation.simulate import simulate
    scenario = Scenario.from_yaml(scenario_file(SCENARIO))
    sim = simulate(iscr, duration=2.0, rate=5.0, seed=0, truth="cosserat", scenario=scenario)
    write_simulation(sim, tmp_path / "recording")
    msgs = read_for_robot(tmp_path / "recording", iscr).measurements
    evs = {}
    for name, res in (("smoother", Smoother(iscr).smooth(msgs)), ("ekf", run_tracker(iscr, msgs))):
        write_estimates(tmp_path / name, to_estimates(iscr, res), iscr.base_frame)
        evs[name] = evaluate_bags(tmp_path / name, tmp_path / "recording", iscr)
    said = []
    text = design_section(iscr, robot_file("iscr_designed"), DemoRecording(scenario, 2.0, 5.0, 0), evs,
                          tmp_path / "designed", said.append)
    assert said and "the designed routing" in said[0]
    assert "## Routing design: the default robot beside its designed twin" in text
    rows = [ln.split("|")[1:-1] for ln in text.splitlines() if ln.startswith(("| default |", "| designed |"))]
    assert [r[0].strip() for r in rows] == ["default", "default", "designed", "designed"]
    assert [r[1].strip() for r in rows] == ["8", "8", "20", "20"]
    assert [r[2].strip() for r in rows] == ["8/10", "8/10", "10/10", "10/10"]  # rank from the strings alone
    assert float(rows[0][5]) == round(evs["smoother"].tip_position.rms, 2)
    assert all(float(r[5]) > 0 for r in rows)  # measured tip RMS [mm]
    assert "Measured tip RMS ratio, designed / default: factor-graph smoother " in text
    for f in ("designed/recording/metadata.yaml", "designed/smoother/metadata.yaml", "designed/ekf/metadata.yaml"):
        assert (tmp_path / f).exists(), f
