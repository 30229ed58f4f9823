"""Noise tuning: the likelihood is the EKF's, its derivatives are exact, tune recovers known noise,
and parameters the recording says nothing about are left alone."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from helpers import tame_description
from iscr_fusion.cli.tuning import format_result
from iscr_fusion.estimation.likelihood import Linearization, Problem, ekf_pass
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import TrackerParams
from iscr_fusion.estimation.tune import tune
from iscr_fusion.estimation.tuning.result import Reason, Status
from iscr_fusion.estimation.types import Measurement, sorted_by_time
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate


def measurements(sim) -> list[Measurement]:
    return sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                          + [Measurement(t, "joints", d) for t, d in sim.joints])


def known_noise() -> dict:
    """The truth: slow joints (so that the encoder noise is identifiable), every curvature mode moving."""
    d = tame_description()
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["process_sigma"] = [1.0, 1.0, 1.0]
        else:
            e["process_sigma"] = 0.002
    return d


def wrong(d: dict) -> Robot:
    """A hand-set description with every sigma off by a factor 2 to 3."""
    d = copy.deepcopy(d)
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["process_sigma"] = [3 * v for v in e["process_sigma"]]
            for p in e["strings"]:
                p["sigma"] *= 0.5
            for p in e["tendons"]:
                p["sigma"] *= 2.0
        else:
            e["process_sigma"] *= 0.3
            e["encoder_sigma"] *= 2.0
    return Robot.from_dict(d)


@pytest.fixture(scope="module")
def strained(single) -> Robot:
    """The single-segment robot with its axial strain in the estimation state too."""
    d = copy.deepcopy(single.description)
    d["chain"][0].update(axial_strain_sigma=5e-4, axial_strain_process_sigma=1e-4)
    return Robot.from_dict(d)


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_the_likelihood_pass_is_the_trackers_ekf(strained, motion):
    single = strained
    sim = simulate(single, duration=4.0, rate=20.0, seed=2, tendon_bias=True)
    ms = measurements(sim)
    layout = StateLayout(single, motion, tendon_bias=True)
    prob = Problem.build(layout, ms)
    res = ekf_pass(prob, np.ones(layout.size), np.ones(len(prob.group_names)), record=True)
    tr = run_tracker(single, ms, TrackerParams(motion=motion, gate=None, tendon_bias=True))
    strings_means = [m for m, st in zip(res.means, prob.steps) if st.groups and st.groups[0][0].kind == "strings"]
    assert len(strings_means) == len(tr.means)
    # the tracker's estimate at a strings message includes the joints message of the same stamp
    after_joints = res.means[1::2]
    assert max(np.abs(a - b).max() for a, b in zip(after_joints, tr.means)) < 1e-9
    assert np.isclose(res.nis.sum(), sum(v for v, _ in tr.nis), rtol=1e-9)
    assert res.dof.sum() == sum(d for _, d in tr.nis)
    # the linearisation at its own reference point is the same likelihood
    lin = Linearization(prob, res)
    assert np.isclose(lin.loglik(np.ones(layout.size), np.ones(len(prob.group_names))), res.loglik, rtol=1e-12)


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_gradients_and_smoother_statistics_match_central_differences(strained, motion, rng):
    single = strained
    sim = simulate(single, duration=3.0, rate=20.0, seed=1, tendon_bias=True)
    layout = StateLayout(single, motion, tendon_bias=True)
    prob = Problem.build(layout, measurements(sim))
    G = len(prob.group_names)
    lin = Linearization(prob, ekf_pass(prob, np.ones(layout.size), np.ones(G), record=True))
    n = layout.n_q
    sets = [[0, 1], [6], list(layout.bias_index.values()), [layout.strain_index["seg1"]]]
    if motion == "constant_velocity":
        sets = [s + [i + n for i in s if i < n] for s in sets]
    sm = np.zeros((len(sets) + G, layout.size))
    gm = np.zeros((len(sets) + G, G))
    for i, s in enumerate(sets):
        sm[i, s] = 1.0
    for g in range(G):
        gm[len(sets) + g, g] = 1.0
    u = rng.normal(scale=0.3, size=len(sm))

    def ll(v):
        return lin.loglik(np.exp(sm.T @ v), np.exp(gm.T @ v))

    fd = np.array([(ll(u + 1e-5 * e) - ll(u - 1e-5 * e)) / 2e-5 for e in np.eye(len(u))])
    value, g, info = lin.score(np.exp(sm.T @ u), np.exp(gm.T @ u), sm, gm)
    assert np.isclose(value, ll(u), rtol=1e-10)  # two evaluations of one sum, in different orders
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-4 * np.abs(fd).max())
    assert np.all(np.linalg.eigvalsh(info) > 0)
    st = lin.statistics(np.exp(sm.T @ u), np.exp(gm.T @ u))  # Fisher's identity from the RTS smoother
    g2 = [st.process[np.ix_(s, s)].sum() - len(s) * st.steps + (st.prior[s].sum() - len(s) if i == 2 else 0.0)
          for i, s in enumerate(sets)] + list(st.sensor - st.count)
    assert np.allclose(g2, fd, rtol=1e-5, atol=1e-4 * np.abs(fd).max())


def test_tune_recovers_known_process_and_sensor_noise():
    truth = known_noise()
    robot = Robot.from_dict(truth)
    sim = simulate(robot, duration=60.0, rate=20.0, seed=3, truth_motion="random_walk")
    res = tune(wrong(truth), measurements(sim), params=("process", "sensors"))
    true = Robot.from_dict(truth)
    checked = 0
    for pr in res.params:
        p = pr.parameter
        assert pr.status is Status.TUNED, (p.name, pr.status, pr.reason)
        if p.kind == "process":
            want = true.process_sigma[p.states[0]]
            tol = 0.15
        elif p.element == "encoders":
            want, tol = true.joints[0].encoder_sigma, 0.10
        else:
            kind = "tendons" if "tendons" in p.name else "strings"
            want, tol = getattr(true.segment(p.element), kind).sigmas[0], 0.10
        assert abs(pr.after[0] / want - 1) < tol, (p.name, pr.after[0], want)
        assert pr.std < tol  # and it says how well it knows
        checked += 1
    assert checked == 3 + 2 * 3 + 2 * 2 + 1
    assert res.loglik_after > res.loglik_before
    lo, hi = 0.9, 1.1
    assert np.all((res.nis_after > lo) & (res.nis_after < hi)), res.nis_after
    assert not np.all((res.nis_before > lo) & (res.nis_before < hi))


def test_no_information_leaves_a_parameter_unchanged_and_says_so(iscr):
    sim = simulate(iscr, duration=6.0, rate=10.0, seed=4)
    strings_only = [m for m in measurements(sim) if m.kind == "strings"]  # no tendons, no encoders
    res = tune(iscr, strings_only, params=("process", "sensors", "bias"))
    by_name = {pr.parameter.name: pr for pr in res.params}
    for name in ("seg1 tendons sigma", "seg2 tendons sigma", "encoders encoder_sigma", "j1 process_sigma"):
        pr = by_name[name]
        assert pr.status is Status.NO_INFORMATION and pr.reason is Reason.NO_READINGS and pr.scale == 1.0
        assert np.allclose(pr.after, pr.before)
    assert by_name["seg1 tendons sigma"].missing == "readings of seg1 tendons"
    assert by_name["seg1 strings sigma"].status in (Status.TUNED, Status.BOUNDED)
    text = format_result(res)
    assert "no information: no readings of seg1 tendons" in text
    tuned = res.tuned_robot
    assert tuned.segment("seg1").tendons.sigmas.tolist() == iscr.segment("seg1").tendons.sigmas.tolist()
    assert all(j.encoder_sigma == k.encoder_sigma for j, k in zip(tuned.joints, iscr.joints))
    assert np.all(tuned.process_sigma > 0) and np.all(tuned.segment("seg2").strings.sigmas > 0)
    # biases: without tendon_bias the bias_sigma is not a parameter of the estimator
    single = Robot.from_yaml(iscr_fusion_robot("single_segment.yaml"))
    sim = simulate(single, duration=4.0, rate=10.0, seed=0)
    res = tune(single, measurements(sim), params=("bias",))
    (pr,) = res.params
    assert pr.status is Status.NO_INFORMATION and pr.reason is Reason.NOT_ESTIMATED and res.edits == []
    assert "(no tendon_bias / --tendon-bias)" in format_result(res)


def iscr_fusion_robot(name: str) -> str:
    from helpers import ROBOTS
    return str(ROBOTS / name)


def test_sigmas_stay_positive_and_bounded_on_a_flat_likelihood(iscr):
    """A recording that says nothing about the twist's process noise: the scale stays finite and positive."""
    sim = simulate(iscr, duration=3.0, rate=10.0, seed=5)
    res = tune(iscr, measurements(sim), params=("process",))
    for pr in res.params:
        assert np.all(pr.after > 0) and np.all(np.isfinite(pr.after))
        assert 1e-3 <= pr.scale <= 1e3


def test_tuned_smoother_beats_the_hand_set_noise_on_cosserat_truth(iscr):
    """A real elastic rod (Cosserat truth: shear, extension, tendon tensions) for the modal
    estimators: tuning on the recording itself (no truth) lowers the smoother's tip error and
    keeps its tip covariance consistent (NEES of a 3D error: 3) on 30 s at 25 Hz, long and dense
    enough that an unmodelled bias would show (without the axial-strain states the tuned NEES was
    8.3 on 60 s at 50 Hz)."""
    from helpers import SCENARIOS
    from iscr_fusion.conventions import DEFAULT_PROPAGATION
    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.simulation.scenario import Scenario

    def tip_stats(robot, res, truth):
        err, nees = [], []
        for est, T in zip(to_estimates(robot, res, 2, DEFAULT_PROPAGATION), truth):  # the strains stretch the tip
            C = est.tip_cov
            e = T[:3, 3] - est.tip[:3, 3]
            err.append(np.linalg.norm(e))
            nees.append(e @ np.linalg.solve(C[:3, :3], e))
        return float(np.mean(err)), float(np.mean(nees))

    sc = Scenario.from_yaml(SCENARIOS / "unloaded_motion.yaml")
    for seed in range(3):
        sim = simulate(iscr, duration=30.0, rate=25.0, seed=seed, truth="cosserat", scenario=sc)
        ms = measurements(sim)
        res = tune(iscr, ms)
        tuned = res.tuned_robot
        e0, n0 = tip_stats(iscr, Smoother(iscr).smooth(ms), sim.truth_tip)
        e1, n1 = tip_stats(tuned, Smoother(tuned, motion=res.motion).smooth(ms), sim.truth_tip)
        print(f"seed {seed}: smoother tip error {1e3 * e0:.2f} mm hand-set -> {1e3 * e1:.2f} mm tuned "
              f"(ratio {e1 / e0:.2f}), tip NEES {n0:.2f} -> {n1:.2f} ({res.motion})")
        assert e1 < e0
        assert 2.0 <= n1 <= 4.5


def test_statuses_reasons_and_methods():
    """Every reason gives one status; the written statuses are tuned, at bound and bounded; the
    optimisers' names are the command line's."""
    import typing

    from iscr_fusion.conventions import TUNE_METHODS
    from iscr_fusion.estimation.tuning.result import Method
    assert {r.status for r in Reason} == set(Status)
    assert {s for s in Status if s.changed} == {Status.TUNED, Status.AT_BOUND, Status.BOUNDED}
    assert typing.get_args(Method) == TUNE_METHODS
    assert [Status(s.value) for s in Status] == list(Status)


def test_edits_are_what_the_scales_change(iscr):
    """``noise_edits``: one edit per value that changes (a segment's process_sigma as its 3-vector,
    the encoder group as one edit per joint, ``motion`` where it differs), none for a scale of 1;
    ``edited`` applies them; ``description_edits`` finds the same edits between the descriptions."""
    from iscr_fusion.estimation.tuning.edits import apply_edits, description_edits, edited, noise_edits
    from iscr_fusion.estimation.tuning.parameters import parameters
    from iscr_fusion.estimation.tuning.result import DescriptionEdit
    sim = simulate(iscr, duration=1.0, rate=10.0, seed=0)
    layout = StateLayout(iscr, "random_walk")
    ps, unseen = parameters(layout, Problem.build(layout, measurements(sim)), {"process", "sensors"})
    assert unseen == []
    by = {p.name: p for p in ps}
    scaled = [(by["seg1 process_sigma u_y"], 2.0), (by["encoders encoder_sigma"], 0.5), (by["seg2 strings sigma"], 1.0),
              (by["j3 process_sigma"], 0.25)]
    edits = noise_edits(iscr, scaled, "constant_velocity")
    assert set(edits) == {DescriptionEdit("seg1", "process_sigma", (3.0, 6.0, 1.0)),
                          DescriptionEdit("j1", "encoder_sigma", 0.00025), DescriptionEdit("j2", "encoder_sigma", 0.00025),
                          DescriptionEdit("j3", "encoder_sigma", 0.00025), DescriptionEdit("j3", "process_sigma", 0.125),
                          DescriptionEdit("", "motion", "constant_velocity")}
    assert len(edits) == len(set(edits))
    tuned = edited(iscr, edits)
    u_y = by["seg1 process_sigma u_y"].states
    assert np.allclose(tuned.process_sigma[u_y], 2.0 * iscr.process_sigma[u_y])
    others = np.setdiff1d(np.arange(iscr.state_size), np.concatenate([u_y, by["j3 process_sigma"].states]))
    assert np.array_equal(tuned.process_sigma[others], iscr.process_sigma[others])
    assert [j.encoder_sigma for j in tuned.joints] == [0.00025] * 3
    assert tuned.segment("seg2").strings.sigmas.tolist() == iscr.segment("seg2").strings.sigmas.tolist()
    assert set(description_edits(iscr.description, tuned.description)) == set(edits)
    d = copy.deepcopy(iscr.description)
    apply_edits(d, description_edits(iscr.description, tuned.description))
    assert d == tuned.description
    assert noise_edits(iscr, [(p, 1.0) for p in ps], "random_walk") == []


def test_standard_deviations_from_an_information_matrix():
    from iscr_fusion.estimation.tuning.uncertainty import std
    info = np.array([[2.0, 1.0], [1.0, 2.0]])
    assert np.allclose(std(info), np.sqrt(np.diag(np.linalg.inv(info))))
    assert std(np.array([[4.0, 0.0], [0.0, 0.0]])).tolist() == [0.5, np.inf]  # no information
    assert std(np.array([[4.0, 2.0], [2.0, 1.0]])).tolist() == [0.5, np.inf]  # singular: the least informed dropped


def test_uncertainty_on_a_known_likelihood():
    """``assess`` on a likelihood whose shape is known: a sharp peak (tuned), a flat one (not
    determined, back to scale 1), one flat below and steep above (bounded from above: set where
    the likelihood is ``ONE_SIDED_DROP`` below its maximum), one at the bound (at bound)."""
    from iscr_fusion.estimation.tuning.parameters import BOUND, NoiseParameter
    from iscr_fusion.estimation.tuning.uncertainty import ONE_SIDED_DROP, ONE_SIDED_STEPS, assess
    lim = np.log(BOUND)

    def f(u):
        return -0.5 * ((u[0] - 0.3) / 0.05) ** 2 - 10.0 * max(u[2], 0.0) ** 2 - 100.0 * (u[3] - 8.0) ** 2

    class Lin:
        def loglik(self, d, r):
            return f(np.log(d))

        def score(self, d, r, sm, gm):
            return f(np.log(d)), np.zeros(4), np.diag([400.0, 1e-6, 1e-4, 200.0])

    class Obj:
        def __init__(self):
            self.lin, self.masks = Lin(), (None, None)
            self.params = [NoiseParameter(f"p{i}", "process", "seg1", -1, np.array([i]), -1, np.ones(1), "1",
                                          "process_sigma", ("seg1",)) for i in range(4)]

        def scales(self, u):
            return np.exp(u), np.ones(1)

    u = np.array([0.3, 0.0, 0.0, lim])
    results, u_after = assess(Obj(), u)
    assert [r.reason for r in results] == [Reason.FIT, Reason.FLAT, Reason.BOUNDED_ABOVE, Reason.ABOVE_BOUND]
    assert [r.status for r in results] == [Status.TUNED, Status.NOT_DETERMINED, Status.BOUNDED, Status.AT_BOUND]
    assert np.isclose(results[0].scale, np.exp(0.3)) and np.isclose(results[0].std, 0.05)
    assert results[1].scale == 1.0 and np.isclose(results[1].std, 1e3)
    edge = np.sqrt(ONE_SIDED_DROP / 10.0)  # 10 u^2 = ONE_SIDED_DROP
    assert edge - lim / 2**ONE_SIDED_STEPS <= u_after[2] <= edge
    assert np.isclose(results[2].scale, np.exp(u_after[2]))
    assert np.isclose(results[3].scale, BOUND)
    assert u[2] == 0.0  # the input is not modified
