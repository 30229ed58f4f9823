"""Routing design: the optimiser finds closed-form optima, respects its bounds, and the shipped
designed robot beats the default one, predicted and measured."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from helpers import ROBOTS, SCENARIOS, central_difference, tip_rms
from iscr_fusion.errors import RobotDescriptionError
from iscr_fusion.evaluation import design as dz
from iscr_fusion.evaluation.design_space import HelicalFamily, TableFamily
from iscr_fusion.evaluation.observability import analyze_robot
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.scenario import Scenario

L = 0.25
SIGMA = 1e-4


def segment_robot(strings, modes=(1, 1, 0), tendons=(), design=None):
    seg = {"type": "continuum", "name": "s", "length": L, "modes": list(modes), "strings": list(strings),
           "tendons": list(tendons)}
    if design is not None:
        seg["design"] = design
    return Robot.from_dict({"name": "t", "chain": [seg]})


def parallel(n, phases_deg, radius=0.008):
    return [{"name": f"s/s{i + 1}", "routing": "parallel", "radius": radius, "phase_deg": float(p), "sigma": SIGMA}
            for i, p in zip(range(n), phases_deg)]


@pytest.mark.parametrize("criterion", ["D", "A", "tip"])
def test_equal_phase_spacing_and_largest_radius_for_constant_curvature(criterion):
    """Constant-curvature modes, three full-length parallel strings at the straight shape: the
    information is ``Lambda + sum_i (r L / sigma)^2 v_i v_i^T`` with ``v_i`` the unit vector at
    ``phi_i - 90 deg``; every criterion is optimal for the tight frame ``sum_i v_i v_i^T = 3/2 I``
    (``sum_i exp(2 i phi_i) = 0``) at the largest radius.  With 100 deg of spacing the only tight
    frame left is 120 deg spacing."""
    robot = segment_robot(parallel(3, [0, 10, 20]))  # a bad, infeasible start
    cons = dz.Constraints((0.005, 0.012), 100.0, 0.0, L)
    res = dz.design_segment(robot, robot.segment("s"), [robot.zero_state()], criterion, constraints=cons,
                            starts=4, seed=1)
    phases = np.sort(np.mod([s.phase for s in res.after], 2 * np.pi))
    gaps = np.rad2deg(np.diff(np.concatenate([phases, [phases[0] + 2 * np.pi]])))
    assert np.allclose(gaps, 120.0, atol=0.05), gaps
    assert all(s.kind == "parallel" and s.end == L for s in res.after)
    assert np.allclose([s.radius for s in res.after], 0.012)
    # the closed-form optimum of the criterion
    lam = 1.0 / 10.0**2  # default prior_sigma 10 1/m on u_x, u_y
    info = (lam + 1.5 * (0.012 * L / SIGMA) ** 2) * np.eye(2)
    A = np.array([[0.0, L**2 / 2], [-(L**2) / 2, 0.0], [0.0, 0.0]])  # tip position per (c_x, c_y), straight
    expected = {"D": -np.log(np.linalg.det(info)), "A": np.trace(np.linalg.inv(info)),
                "tip": np.trace(A @ np.linalg.inv(info) @ A.T)}[criterion]
    assert res.value_after == pytest.approx(expected, rel=1e-6)
    assert res.value_after < res.value_before
    assert dz.violations(res.after, L, cons) == []


def test_tip_criterion_matches_the_observability_tip_std():
    """The per-segment tip criterion of a one-segment robot is its tip variance from analyze."""
    robot = segment_robot(parallel(4, [0, 90, 180, 270]), modes=(2, 2, 1))
    prob = dz.SegmentProblem(robot, robot.segment("s"), [robot.zero_state()], "tip")
    value = prob.value([dz.StringRouting.from_spec(p) for p in robot.segment("s").strings.paths])
    rep = analyze_robot(robot, samples=0)
    assert np.sqrt(value) * 1e3 == pytest.approx(rep.robot_tip_std_mm["all sensors + prior"], rel=1e-9)


def test_spacing_and_table_constraint_jacobians_match_central_differences():
    rng = np.random.default_rng(0)
    cons = dz.Constraints((0.008, 0.01), 15.0, 1.0, 0.06)
    names, sig = [f"s{i}" for i in range(4)], [SIGMA] * 4
    hel = HelicalFamily(names, sig, L, cons)
    th = hel.base.copy()
    th[:, 0], th[:, 1] = [0.1, 1.7, 3.3, 4.9], 0.5
    th[:, 2], th[:, 3] = [0.3, -0.2, 0.1, 0.5], [0.2, 0.7, 0.4, 0.9]
    u = hel.prepare(th[hel.free])
    J = hel._spacing(u)[1]
    assert np.allclose(J, central_difference(lambda v: hel._spacing(v)[0], u, 1e-7), atol=1e-6)
    tab = TableFamily(names, sig, L, cons, 6)
    th = tab.base.copy()
    th[:, :6] = rng.uniform(0, 2 * np.pi, (4, 1)) + np.cumsum(rng.normal(scale=0.3, size=(4, 6)), axis=1)
    th[:, 6:12], th[:, -1] = rng.uniform(0.2, 0.8, (4, 6)), 0.5
    u = tab.prepare(th[tab.free])
    J = tab._constraints(u)[1]
    assert np.allclose(J, central_difference(lambda v: tab._constraints(v)[0], u, 1e-7), atol=1e-6)


def test_stretch_sensitivity_matches_the_rod_path_length():
    """``dl/d(epsilon)`` of a helix equals the derivative of the Cosserat path length at ``v = (1 + eps) e3``."""
    from iscr_fusion.simulation.cosserat import path_lengths
    robot = segment_robot([{"name": "s/h", "routing": "helical", "radius": 0.01, "phase_deg": 30, "turns": 0.8,
                            "end": 0.2, "sigma": SIGMA}], modes=(2, 2, 1))
    seg = robot.segment("s")
    s = np.linspace(0, L, 801)
    u = np.zeros((1, len(s), 3))

    def length(eps):
        v = np.broadcast_to([0.0, 0.0, 1.0 + eps[0]], (1, len(s), 3))
        return path_lengths(seg, "strings", s, u, v)[0]

    d = dz.stretch_sensitivity(seg.strings.paths, seg.quadrature_order)
    assert d == pytest.approx(central_difference(length, np.zeros(1), 1e-6)[:, 0], rel=1e-6)


def test_helices_keep_their_spacing_and_bounds_with_every_option():
    robot = Robot.from_yaml(ROBOTS / "iscr.yaml")
    seg = robot.segment("seg2")
    cons = dz.Constraints((0.006, 0.008), 25.0, 0.7, 0.08)
    states = [robot.zero_state()]
    res = dz.design_segment(robot, seg, states, "tip", 5, cons, starts=1, seed=2, axial_strain=2e-4)
    assert dz.violations(res.after, seg.length, cons) == []
    assert [s.name for s in res.after] == ["seg2/s1", "seg2/s2", "seg2/s3", "seg2/s4", "seg2/s5"]
    assert all(s.sigma == SIGMA for s in res.after)
    again = dz.design_segment(robot, seg, states, "tip", 5, cons, starts=1, seed=2, axial_strain=2e-4)
    assert again.after == res.after  # deterministic for a seed


def test_table_routing_refines_the_helical_design():
    robot = segment_robot(parallel(3, [0, 120, 240], radius=0.01), modes=(1, 1, 1))
    seg = robot.segment("s")
    cons = dz.Constraints((0.009, 0.01), 30.0, 0.5, 0.1)
    states = [robot.zero_state()]
    hel = dz.design_segment(robot, seg, states, "tip", 3, cons, starts=1, seed=0)
    tab = dz.design_segment(robot, seg, states, "tip", 3, cons, starts=1, seed=0, family="table", knots=4)
    assert all(s.kind == "table" and len(s.table_s) == 4 for s in tab.after)
    assert dz.violations(tab.after, L, cons) == []
    assert tab.value_after <= hel.value_after * 1.01
    with pytest.raises(dz.DesignError, match="radius range"):
        dz.design_segment(robot, seg, states, "tip", 3, dz.Constraints((0.01, 0.01), 30.0, 0.5, 0.1),
                          family="table")


def test_a_segment_without_strings_gets_new_ones():
    tendons = [{"name": f"s/t{i}", "routing": "parallel", "radius": 0.012, "phase_deg": 90 * i, "sigma": 5e-4}
               for i in range(4)]
    robot = segment_robot([], tendons=tendons)
    seg = robot.segment("s")
    with pytest.raises(dz.DesignError, match="radius range"):
        dz.segment_constraints(robot, seg)
    cons = dz.Constraints((0.008, 0.008), 30.0, 0.0, L)
    with pytest.raises(dz.DesignError, match="--string-sigma"):
        dz.design_segment(robot, seg, [robot.zero_state()], "tip", 3, cons, starts=1)
    res = dz.design_segment(robot, seg, [robot.zero_state()], "tip", 3, cons, starts=1, string_sigma=2e-4)
    assert [(s.name, s.sigma) for s in res.after] == [("s/s1", 2e-4), ("s/s2", 2e-4), ("s/s3", 2e-4)]
    assert res.value_before > res.value_after and res.to_dict()["criterion_after"] > 0


def test_bounds_that_no_routing_satisfies_are_design_errors():
    robot = Robot.from_yaml(ROBOTS / "iscr.yaml")
    seg = robot.segment("seg1")
    for cons, msg in [(dz.Constraints((0.01, 0.01), 50.0, 1.0, 0.1), "cannot be 50 deg apart"),
                      (dz.Constraints((0.012, 0.01), 15.0, 1.0, 0.1), "radius range"),
                      (dz.Constraints((0.01, 0.01), 15.0, 1.0, 0.3), "minimum end"),
                      (dz.Constraints((0.01, 0.01), 15.0, -1.0, 0.1), "maximum turns")]:
        with pytest.raises(dz.DesignError, match=msg):
            dz.design_segment(robot, seg, [robot.zero_state()], "tip", 8, cons, starts=1)


def test_design_block_of_the_description():
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    d["chain"][3]["design"] = {"radius": [0.008, 0.011], "min_spacing_deg": 20, "max_turns": 0.5, "min_end": 0.1}
    robot = Robot.from_dict(d)
    cons = dz.segment_constraints(robot, robot.segment("seg1"))
    assert cons == dz.Constraints((0.008, 0.011), 20.0, 0.5, 0.1)
    assert dz.segment_constraints(robot, robot.segment("seg1"), {"max_turns": 0.0, "radius": None}).max_turns == 0.0
    assert dz.segment_constraints(robot, robot.segment("seg2")) == dz.Constraints((0.008, 0.008), 15.0, 1.0, 0.05)
    for block, msg in [({"radius": [0.011, 0.008]}, "min <= max"), ({"min_end": 0.3}, "segment length"),
                       ({"min_spacing_deg": 200}, "must be < 180"), ({"max_turns": -1}, ">= 0"),
                       ({"spacing": 3}, "unknown key")]:
        d["chain"][3]["design"] = block
        with pytest.raises(RobotDescriptionError, match=msg):
            Robot.from_dict(d)


# --------------------------------------------------------------------------- the shipped designed robot
@pytest.fixture(scope="module")
def designed() -> Robot:
    return Robot.from_yaml(ROBOTS / "iscr_designed.yaml")


def test_designed_robot_observes_every_mode_and_halves_the_predicted_tip_std(iscr, designed):
    before, after = analyze_robot(iscr, samples=20), analyze_robot(designed, samples=20)
    for seg in after.segments:
        assert seg.rank == len(seg.coefficient_names) and seg.unobservable == []
    key = "all sensors + prior"
    straight0, straight1 = before.robot_tip_std_mm[key], after.robot_tip_std_mm[key]
    assert straight1 <= 5.5 and straight1 <= 0.5 * straight0, (straight0, straight1)
    assert after.robot_tip_std_mm_bent[key][0] <= 0.5 * before.robot_tip_std_mm_bent[key][0]
    print(f"\npredicted robot tip std, straight: {straight0:.2f} mm -> {straight1:.2f} mm")


def test_designed_robot_keeps_the_default_robot_elsewhere(iscr, designed):
    d0 = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    d1 = yaml.safe_load((ROBOTS / "iscr_designed.yaml").read_text())
    for e0, e1 in zip(d0["chain"], d1["chain"]):
        assert {k: v for k, v in e0.items() if k != "strings"} == {k: v for k, v in e1.items() if k != "strings"}
        if "strings" in e0:
            assert len(e1["strings"]) == 10 and [s["name"] for s in e1["strings"][:4]] == [s["name"] for s in e0["strings"]]
    text = (ROBOTS / "iscr_designed.yaml").read_text()
    assert "iscr-fusion design --robot datasets/robots/iscr.yaml" in text.splitlines()[0]
    for line in (ROBOTS / "iscr.yaml").read_text().splitlines():
        if "seg1/s" not in line and "seg2/s" not in line:
            assert line in text  # every other line (comments included) as written


def test_designed_robot_measures_a_lower_cosserat_tip_error(iscr, designed, tmp_path):
    """Measured, not only predicted: the same Cosserat-truth scenario and seed for both robots (the
    rod's shape does not depend on the strings), smoothed by the factor graph."""
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.io.bags import read_for_robot, write_simulation
    from iscr_fusion.simulation.simulate import simulate
    scenario = Scenario.from_yaml(SCENARIOS / "tip_load.yaml")
    err = {}
    for name, robot in (("default", iscr), ("designed", designed)):
        sim = simulate(robot, duration=12.0, rate=5.0, seed=3, truth="cosserat", scenario=scenario)
        write_simulation(sim, tmp_path / name)
        res = Smoother(robot).smooth(read_for_robot(tmp_path / name, robot).measurements)
        err[name] = tip_rms(robot, res.means, sim.truth_tip)
    ratio = err["designed"] / err["default"]
    print(f"\nsmoothed tip RMS on Cosserat truth (tip_load, 12 s at 5 Hz, seed 3): default "
          f"{1e3 * err['default']:.2f} mm, designed {1e3 * err['designed']:.2f} mm, ratio {ratio:.2f}")
    assert ratio < 0.9, err


@pytest.mark.slow
def test_the_shipped_designed_robot_is_what_its_command_makes(tmp_path, monkeypatch):
    """``datasets/robots/iscr_designed.yaml`` names the command that made it (its first line); run
    again, it writes the same description."""
    import shlex

    from helpers import ROOT
    from iscr_fusion.cli import main
    shipped = (ROBOTS / "iscr_designed.yaml").read_text()
    command = shipped.splitlines()[0].split("`")[1]
    args = shlex.split(command)[1:]
    args[args.index("--out") + 1] = str(tmp_path / "again.yaml")
    monkeypatch.chdir(ROOT)
    assert main([*args, "--quiet"]) == 0
    header = 3  # the comment lines naming the command and the predicted figures
    again = (tmp_path / "again.yaml").read_text()
    assert again.splitlines()[header:] == shipped.splitlines()[header:]
    assert again.splitlines()[1:header] == shipped.splitlines()[1:header]
