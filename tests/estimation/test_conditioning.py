"""Weakly observable directions: found, reported, pinned; the constant-velocity smoother stays
determined along them and names the state it cannot marginalise."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
import yaml

from helpers import ROBOTS
from iscr_fusion.errors import EstimationError
from iscr_fusion.estimation.smoother import Smoother, X
from iscr_fusion.estimation.types import Measurement, sorted_by_time
from iscr_fusion.estimation.weak import pin_weak_directions, weak_directions
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate


def strings_only(robot, seconds=4.0, rate=20.0):
    sim = simulate(robot, duration=seconds, rate=rate, seed=3, truth="modal")
    return sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                          + [Measurement(t, "joints", {k: v for k, v in d.items() if "/t" not in k})
                             for t, d in sim.joints])


def test_unobserved_directions_are_found_from_the_sensors_that_report(iscr):
    assert not [d for d in weak_directions(iscr) if d.kind == "unobserved"]  # tendons see every mode
    ms = strings_only(iscr, 1.0)
    dirs = [d for d in weak_directions(iscr, ms) if d.kind == "unobserved"]
    assert [d.segment for d in dirs] == ["seg1", "seg2"]
    for d in dirs:  # analyze's unseen direction: -0.82 cx0 + 0.57 cx1
        c = d.vector[iscr.slices[d.segment]]
        assert abs(abs(c[0]) - 0.82) < 0.02 and abs(abs(c[1]) - 0.57) < 0.02 and d.component == 0
        assert "unobserved by the readings to first order" in d.describe()


def test_twist_unseen_by_parallel_strings_is_dropped_by_the_pin(tmp_path):
    d = yaml.safe_load((ROBOTS / "single_segment.yaml").read_text())
    for p in d["chain"][0]["strings"]:
        if p["routing"] == "helical":
            p["routing"] = "parallel"
            del p["turns"]
    robot = Robot.from_dict(d)
    dirs = weak_directions(robot)
    twist = [w for w in dirs if w.kind == "unobserved" and w.component == 2]
    assert twist and abs(twist[0].vector[robot.slices["seg1"]][-1]) > 0.99
    pinned, notes = pin_weak_directions(robot)
    assert pinned.segment("seg1").modes == (3, 3, 0) and any("dropped mode twist" in n for n in notes)
    assert any("not pinned (it mixes components" in n for n in notes)  # the cx2/cy2 mix is only reported


def test_constant_velocity_smoother_converges_with_an_unobserved_mode(iscr):
    ms = strings_only(iscr, 4.0)
    sm = Smoother(iscr, motion="constant_velocity")
    res = sm.smooth(ms)
    assert res.info["iterations"].endswith("(converged)") and "2 direction(s)" in res.info["conditioning"]
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in res.covs)
    # the conditioning adds no readings: chi2/dof is over the measurement factors only
    assert res.counts["readings"] == sum(len(m.readings) for m in ms if m.kind == "strings") + \
        sum(len(m.readings) for m in ms if m.kind == "joints")


def test_an_indeterminate_marginal_is_one_line_naming_the_state(iscr):
    sm = Smoother(iscr, motion="constant_velocity")
    n = sm.layout.size
    g = gtsam.GaussianFactorGraph()
    v = gtsam.Values()
    for k in range(3):
        A = np.eye(n)
        if k == 2:
            A[0, 0] = 0.0  # state 2 has a direction nothing constrains
        g.add(X(k), A, np.zeros(n), gtsam.noiseModel.Unit.Create(n))
        v.insert(X(k), np.zeros(n))
    with pytest.raises(EstimationError, match=r"marginal covariance of state 2, t = 0\.200 s cannot be computed"):
        sm.marginals(g, v, 3, [0, 100_000_000, 200_000_000])


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_chain_marginals_equal_gtsams(iscr, motion):
    from iscr_fusion.estimation.chain import chain_marginals
    sim = simulate(iscr, duration=3.0, rate=20.0, seed=2)
    ms = sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                        + [Measurement(t, "joints", d) for t, d in sim.joints])
    sm = Smoother(iscr, motion=motion)
    res = sm.smooth(ms)
    times, attached = sm.attach(ms)
    C = chain_marginals(sm.layout, times, attached, res.means)
    assert max(np.abs(a - b).max() / np.abs(b).max() for a, b in zip(C, res.covs)) < 1e-9


def test_a_mode_held_still_by_a_tiny_process_noise_still_gets_marginals(iscr):
    """Tuning can find a process noise near zero (here the twist's, bounded from above only): gtsam's
    information-form marginals then fail; the covariance-form RTS smoother of the chain does not."""
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["process_sigma"] = [0.7, 0.6, 0.005]
        else:
            e["process_sigma"] = 0.02
    robot = Robot.from_dict(d)
    sim = simulate(iscr, duration=20.0, rate=50.0, seed=0)
    ms = sorted_by_time([Measurement(t, "strings", x) for t, x in sim.strings]
                        + [Measurement(t, "joints", x) for t, x in sim.joints])
    res = Smoother(robot, motion="constant_velocity").smooth(ms)
    assert res.info["iterations"].endswith("(converged)")
    assert res.info["marginals"].startswith("RTS in covariance form")
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in res.covs)


def test_batched_conditioning_equals_the_per_factor_direction_priors(iscr):
    """The batched smoother's conditioning rows are the gtsam direction-prior factors of the
    per-factor graph: the same optimum and marginals (the same optimiser loop)."""
    from iscr_fusion.estimation.optimizer import optimize
    ms = strings_only(iscr, 2.0)
    sm = Smoother(iscr, motion="constant_velocity")
    res = sm.smooth(ms)
    assert sm.conditioning is not None
    graph, times, _ = sm.build_graph(ms)
    keys = [X(k) for k in range(len(times))]
    ref = optimize(graph, sm.initial_values(ms, times), keys, sm.layout.size)
    means = np.array([ref.values.atVector(k) for k in keys])
    covs = np.array(sm.marginals(ref.linear, ref.values, len(times), times))
    assert np.allclose(np.array(res.means), means, rtol=0, atol=1e-8 * np.abs(means).max())
    assert np.allclose(np.array(res.covs), covs, rtol=1e-6, atol=1e-9 * np.abs(covs).max())
