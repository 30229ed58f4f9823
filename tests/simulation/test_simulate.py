"""Simulator physics: Cosserat rod vs beam theory and arcs; readings vs the truth backbone."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import SCENARIOS
from iscr_fusion.errors import ScenarioError
from iscr_fusion.kinematics.lie import so3_exp
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.cosserat import CosseratRobot
from iscr_fusion.simulation.scenario import Scenario
from iscr_fusion.simulation.simulate import simulate


def rod_robot(EI=0.02, L=0.25):
    return Robot.from_dict({"chain": [{"type": "continuum", "name": "s", "length": L, "modes": [2, 2, 1],
                                       "stiffness": {"EI": EI, "GJ": 0.015, "EA": 1e5, "GA": 4e4}}]})


def test_cosserat_matches_beam_theory_for_a_small_tip_load():
    EI, L = 0.02, 0.25
    rod = CosseratRobot(rod_robot(EI, L), steps=50)
    F = np.array([[0.004, 0.0, 0.0], [0.0, -0.008, 0.0]])
    sol = rod.solve(np.zeros((2, 0)), np.zeros((2, 0)), F, np.zeros((2, 3)))
    assert sol.converged.all()
    beam = F[:, :2].sum(axis=1) * L**3 / (3 * EI)
    defl = sol.tip[:, :2, 3].sum(axis=1)
    assert np.all(np.abs(defl / beam - 1) < 0.02)


def test_cosserat_pure_tip_moment_is_a_constant_curvature_arc():
    EI, L = 0.02, 0.25
    rod = CosseratRobot(rod_robot(EI, L), steps=50)
    M = np.array([[0.0, 0.05, 0.0], [-0.03, 0.0, 0.0]])
    sol = rod.solve(np.zeros((2, 0)), np.zeros((2, 0)), np.zeros((2, 3)), M)
    for k in range(2):
        kappa = M[k] / EI
        for Fi, s in zip(sol.frames[0][k], sol.s[0]):
            assert np.allclose(Fi[:3, :3], so3_exp(kappa * s), atol=1e-9)
        assert np.allclose(sol.u[0][k], kappa, atol=1e-9)


def polyline_length(points):
    return np.linalg.norm(np.diff(points, axis=0), axis=1).sum()


@pytest.mark.parametrize("truth", ["modal", "cosserat"])
def test_readings_agree_with_lengths_from_the_truth_backbone(iscr, truth):
    sim = simulate(iscr, duration=1.0, rate=10.0, seed=1, truth=truth,
                   scenario=Scenario.from_yaml(SCENARIOS / "tip_load.yaml") if truth == "cosserat" else None)
    for k, (t, readings) in enumerate(sim.strings):
        frames = sim.truth_backbone[k]
        for i, seg in enumerate(iscr.segments):
            F = frames[51 * i: 51 * (i + 1)]
            s = np.linspace(0, seg.length, 51)
            for p, l0 in zip(seg.strings.paths, seg.strings.lengths0):
                r, _ = p.routing.offsets(s)
                pts = F[:, :3, 3] + np.einsum("kij,kj->ki", F[:, :3, :3], r)
                n = int(round(p.end / seg.length * 50))
                fine = polyline_length(pts[: n + 1])
                if n % 2 == 0:  # Richardson extrapolation of the chord sum: O(h^4)
                    length = (4 * fine - polyline_length(pts[: n + 1: 2])) / 3
                else:  # chord sum alone: O(h^2), about 2 um here
                    length = fine
                assert abs(readings[p.name] - (length - l0)) < 4 * p.sigma


def test_cosserat_truth_is_not_the_modal_model(iscr):
    """A tip load bends a tendon-driven segment with curvature the modes cannot hold exactly."""
    sc = Scenario.from_dict({"tip_force": [{"type": "constant", "value": [0.0, 0.2, 0.0]}]})
    sim = simulate(iscr, duration=0.1, rate=10.0, truth="cosserat", scenario=sc)
    assert sim.truth_state is None
    from iscr_fusion.estimation.static import solve_shape
    sol = solve_shape(iscr, sim.strings[0][1] | sim.joints[0][1], prior=True)
    err = np.linalg.norm(iscr.tip(sol.mean)[:3, 3] - sim.truth_tip[0][:3, 3])
    assert err > 1e-5  # nonzero model error


def test_simulation_faults(iscr):
    sim = simulate(iscr, duration=2.0, rate=50.0, seed=4, outlier_rate=0.05, dropout_rate=0.1)
    assert sim.counts["outliers"] > 0 and sim.counts["dropouts"] > 0
    n = sum(len(d) for _, d in sim.strings)
    assert n < 101 * 8
    sim = simulate(iscr, duration=1.0, rate=50.0, joint_rate=10.0)
    assert len(sim.joints) == 11 and len(sim.strings) == 51
    assert set(sim.joints[0][1]) == {"j1", "j2", "j3"} | {f"seg{i}/t{k}" for i in (1, 2) for k in range(1, 5)}


def test_tendon_bias_random_walk(single):
    a = simulate(single, duration=5.0, rate=20.0, seed=2, tendon_bias=False)
    b = simulate(single, duration=5.0, rate=20.0, seed=2, tendon_bias=True)
    d = np.array([b.joints[-1][1][f"seg1/t{k}"] - a.joints[-1][1][f"seg1/t{k}"] for k in range(1, 5)])
    assert np.abs(d).max() > 1e-5


def test_shipped_scenarios_load_and_bad_ones_are_named(iscr):
    for p in sorted(SCENARIOS.glob("*.yaml")):
        sc = Scenario.from_yaml(p)
        t = np.linspace(0, 20, 50)
        assert sc.tensions_at(["seg1/t1", "seg2/t3"], t).min() >= 0
        assert sc.force_at(t).shape == (50, 3)
    with pytest.raises(ScenarioError, match=r"tip_force\[0\].type"):
        Scenario.from_dict({"tip_force": [{"type": "wobble"}]})
    with pytest.raises(ScenarioError, match=r"pulse.*start < end"):
        Scenario.from_dict({"tip_force": [{"type": "pulse", "start": 5, "end": 1, "value": [0, 0, 1]}]})
    with pytest.raises(ScenarioError, match="colour: unknown key"):
        Scenario.from_dict({"colour": 1})
    sc = Scenario.from_dict({"joints": {"j9": [{"type": "constant", "value": 1.0}]}})
    sc.joints_at(["j1"], np.zeros(2))
    assert "matches no joint" in sc.warnings[0]
    pulse = Scenario.from_dict({"tip_force": [{"type": "pulse", "start": 2, "end": 8, "ramp": 1, "value": [0, 1, 0]}]})
    f = pulse.force_at(np.array([0.0, 2.5, 5.0, 9.0]))[:, 1]
    assert f[0] == 0 and 0 < f[1] < 1 and f[2] == 1 and f[3] == 0


@pytest.mark.parametrize("case", [
    (np.array([3.0, 0.5, 0.0, 1.0]), np.array([0.05, -0.03, 0.01]), np.array([0.0, 0.002, 0.003])),
    (np.array([0.0, 4.0, 0.0, 0.0]), np.array([0.0, 0.0, -0.2]), np.zeros(3)),
])
def test_shooting_agrees_with_scipy_solve_bvp(single, case):
    from iscr_fusion.simulation.cosserat import solve_bvp_reference
    tau, F, M = case
    s, frames = solve_bvp_reference(single, np.zeros(0), tau, F, M)
    sol = CosseratRobot(single, steps=50).solve(np.zeros((1, 0)), tau[None], F[None], M[None])
    assert np.abs(frames[-1] - sol.tip[0]).max() < 1e-8
    # and along the backbone, at the shooting's nodes
    idx = [np.argmin(np.abs(s - si)) for si in sol.s[0][::10]]
    close = [abs(s[i] - si) < 1e-12 for i, si in zip(idx, sol.s[0][::10])]
    for i, k, ok in zip(idx, range(0, 51, 10), close):
        if ok:
            assert np.abs(frames[i] - sol.frames[0][0, k]).max() < 1e-8
