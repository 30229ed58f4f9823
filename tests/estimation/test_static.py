"""Static shape sensing (the seed's per-sample Gauss-Newton solve, seed eq. 5)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from iscr_fusion.estimation.static import ObservabilityError, is_linear, solve_shape, solve_shape_linear
from iscr_fusion.kinematics.basis import constant_curvature_coefficients
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.kinematics.routing import PathSpec, Routing
from iscr_fusion.kinematics.segment import Segment


def random_bend(seg, rng, bend_deg=90.0):
    d = rng.normal(size=2); d /= np.linalg.norm(d)
    k = np.deg2rad(bend_deg) / seg.length
    c = constant_curvature_coefficients(seg.modes, [k * d[0], k * d[1], 0.0])
    return c + rng.normal(size=seg.n_coeffs) * np.where(np.isin(np.arange(seg.n_coeffs), [0, 3]), 0.0, 1.0)


def test_recovers_random_shapes_noise_free(single, rng):
    seg = single.segment("seg1")
    for _ in range(10):
        c = random_bend(seg, rng, bend_deg=rng.uniform(10, 90))
        sol = solve_shape(seg, seg.string_readings(c), prior=False)
        assert sol.converged
        assert np.abs(sol.mean - c).max() < 1e-9
        # dict input, any order
        names = seg.strings.names[::-1]
        z = dict(zip(names, seg.string_readings(c)[::-1]))
        assert np.abs(solve_shape(seg, z, prior=False).mean - c).max() < 1e-9


def test_converges_from_straight_for_90_degree_bends(single, rng):
    seg = single.segment("seg1")
    for _ in range(10):
        c = random_bend(seg, rng, bend_deg=90.0)
        tip_angle = np.rad2deg(np.arccos(np.clip(seg.tip(c)[2, 2], -1, 1)))
        assert tip_angle > 60
        z = seg.string_readings(c)
        free = solve_shape(seg, z, prior=False)  # from the straight shape
        assert free.converged and np.abs(free.mean - c).max() < 1e-9
        map_ = solve_shape(seg, z, prior=True)  # the prior pulls the MAP slightly towards straight
        from_truth = solve_shape(seg, z, prior=True, x0=c)
        assert map_.converged and np.abs(map_.mean - from_truth.mean).max() < 1e-8
        assert np.abs(map_.mean - c).max() < 0.01


def test_covariance_matches_monte_carlo_and_nees(single):
    rng = np.random.default_rng(7)
    seg = single.segment("seg1")
    c = random_bend(seg, rng, bend_deg=45.0)
    z0 = seg.string_readings(c)
    sig = seg.strings.sigmas
    N = 2000
    est = np.empty((N, seg.n_coeffs))
    nees = np.empty(N)
    for i in range(N):
        sol = solve_shape(seg, z0 + rng.normal(size=z0.size) * sig, prior=False, x0=c)
        est[i] = sol.mean
        e = sol.mean - c
        nees[i] = e @ np.linalg.solve(sol.cov, e)
    cov_mc = np.cov(est.T)
    cov_model = solve_shape(seg, z0, prior=False).cov
    assert abs(np.trace(cov_mc) / np.trace(cov_model) - 1) < 0.10
    lo, hi = chi2.ppf([0.025, 0.975], N * seg.n_coeffs) / N
    assert lo < nees.mean() < hi, (nees.mean(), lo, hi)


def test_unobservable_without_prior_is_refused(iscr):
    seg = iscr.segment("seg1")  # 4 strings, 5 coefficients
    with pytest.raises(ObservabilityError):
        solve_shape(seg, np.zeros(4), prior=False)
    sol = solve_shape(seg, np.zeros(4), prior=True)
    assert np.allclose(sol.mean, 0) and np.all(np.linalg.eigvalsh(sol.cov) > 0)


def test_whole_robot_with_tendons_and_encoders(iscr, rng):
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    x = np.zeros(iscr.state_size)
    x[:3] = [0.2, -0.3, 0.1]
    for seg in iscr.segments:
        x[iscr.slices[seg.name]] = random_bend(seg, rng, 60.0)
    readings = SensorSuite(StateLayout(iscr)).predict(x)
    sol = solve_shape(iscr, readings, prior=False)
    assert sol.converged and np.abs(sol.mean - x).max() < 1e-8
    assert sol.names == iscr.state_names


def planar_segment() -> Segment:
    L = 0.25
    specs = [PathSpec(f"p{i}", Routing("parallel", radius=0.01, phase=np.deg2rad(ph), segment_length=L), e, 1e-4)
             for i, (ph, e) in enumerate([(0, L), (90, L), (180, L / 2), (270, L / 2), (0, L / 4), (90, L / 4),
                                                      (180, 3 * L / 4), (270, 3 * L / 4)])]
    return Segment("planar", L, (3, 3, 0), strings_spec=specs)


def test_closed_form_agrees_with_gauss_newton(rng):
    seg = planar_segment()
    assert is_linear(seg)
    for prior in (True, False):
        c = rng.normal(scale=4.0, size=seg.n_coeffs)
        z = seg.string_readings(c) + rng.normal(size=8) * 1e-4
        a = solve_shape_linear(seg, z, prior=prior)
        b = solve_shape(seg, z, prior=prior)
        assert np.allclose(a.mean, b.mean, atol=1e-9, rtol=1e-9)
        assert np.allclose(a.cov, b.cov, rtol=1e-8, atol=0)
    with pytest.raises(ValueError):
        solve_shape_linear(Robot.from_dict({"chain": [{"type": "continuum", "name": "s", "length": 0.2,
                                                       "modes": [1, 1, 1]}]}).segment("s"), np.zeros(0))


def test_the_axial_strain_state_takes_the_rods_shortening_out_of_the_shape(iscr):
    """A Cosserat rod shortens under its tendons' tension; every path of a segment reads the same
    ``eps l(0)`` offset.  Without the strain state the static solve explains it by a wrong shape; with
    it (the default robot's ``axial_strain_sigma``), it recovers the rod's mean strain and the tip
    error on noise-free readings falls to the rod's own shear and shortening."""
    from iscr_fusion.resources import scenario_file
    from iscr_fusion.simulation.cosserat import CosseratRobot, path_lengths
    from iscr_fusion.simulation.scenario import Scenario
    sc = Scenario.from_yaml(scenario_file("unloaded_motion"))
    t = np.linspace(1.0, 19.0, 12)
    joints = sc.joints_at(iscr.joint_names, t)
    tendons = [p.name for s in iscr.segments for p in s.tendons.paths]
    rod = CosseratRobot(iscr, steps=200).solve(joints, sc.tensions_at(tendons, t), sc.force_at(t), sc.moment_at(t))
    readings = [dict(zip(iscr.joint_names, j)) for j in joints]
    for seg, s, u, v in zip(iscr.segments, rod.s, rod.u, rod.v):
        straight_v = np.zeros_like(v)
        straight_v[..., 2] = 1.0
        for kind, paths in (("strings", seg.strings), ("tendons", seg.tendons)):
            L = path_lengths(seg, kind, s, u, v) - path_lengths(seg, kind, s, 0 * u, straight_v)
            for k in range(len(t)):
                readings[k].update(zip(paths.names, L[k]))
    plain = Robot.from_dict({**iscr.description, "chain": [
        {k: v for k, v in e.items() if not k.startswith("axial_strain")} for e in iscr.description["chain"]]})
    err = {"plain": [], "strain": []}
    for k in range(len(t)):
        for name, robot in (("plain", plain), ("strain", iscr)):
            sol = solve_shape(robot, readings[k], prior=False)
            err[name].append(np.linalg.norm(robot.tip(sol.mean)[:3, 3] - rod.tip[k, :3, 3]))
        for seg, v in zip(iscr.segments, rod.v):
            eps, sd = sol.strain[seg.name]
            true = float(np.mean(v[k, :, 2] - 1.0))
            assert true < -1e-4 and abs(eps - true) < 0.05 * abs(true), (seg.name, eps, true)
            assert 0 < sd < 1e-3  # from one sample of 0.1 mm readings alone (no prior):
            # about 7e-4, more than the strain itself; the estimators determine it over time
    e0, e1 = 1e3 * np.sqrt(np.mean(np.square(err["plain"]))), 1e3 * np.sqrt(np.mean(np.square(err["strain"])))
    print(f"static tip RMS on noise-free Cosserat readings: {e0:.2f} mm inextensible -> {e1:.2f} mm with the strain")
    assert e0 > 0.8 and e1 < 0.4 * e0


def _samples(robot, k: int, seed: int):
    from iscr_fusion.estimation.types import Measurement, nearest_indices, strings_of
    from iscr_fusion.simulation.simulate import simulate
    sim = simulate(robot, duration=(k - 1) / 50.0, rate=50.0, seed=seed)
    msgs = [Measurement(t, "strings", dict(d)) for t, d in sim.strings] + \
        [Measurement(t, "joints", dict(d)) for t, d in sim.joints]
    joints = [m for m in msgs if m.kind == "joints"]
    strings = strings_of(msgs)
    partner = nearest_indices([m.t_ns for m in joints], [m.t_ns for m in strings]).tolist()
    return [{**joints[partner[i]].readings, **m.readings} for i, m in enumerate(strings)]


def test_the_batched_solve_equals_the_per_sample_solve(iscr):
    """``solve_shapes`` (every Gauss-Newton step for the whole stack, samples with different sensors
    in one batch) gives each sample what ``solve_shape`` gives it alone, from the same start."""
    from iscr_fusion.estimation.static import solve_shapes
    samples = _samples(iscr, 40, seed=4)
    samples[3] = {k: v for k, v in samples[3].items() if k != "seg1/s2"}  # a reading missing
    samples[5]["seg2/t1"] = float("nan")  # a reading skipped
    batch = solve_shapes(iscr, samples)
    for r, b in zip(samples, batch):
        one = solve_shape(iscr, r)
        assert one.iterations == b.iterations and one.converged == b.converged
        assert np.allclose(b.state, one.state, rtol=0, atol=1e-10)
        assert np.allclose(b.state_cov, one.state_cov, rtol=1e-9, atol=1e-14)
        assert np.allclose(b.whitened_residual, one.whitened_residual, rtol=0, atol=1e-8)
    assert len(batch[3].whitened_residual) == len(batch[0].whitened_residual) - 1


def test_warm_batches_converge_to_the_same_shapes(iscr):
    """``warm`` (one sample in STRIDE from the straight shape, the rest from those) lands on the
    solutions of the cold solve, to within the flat directions' determinacy (1e-6 in the state)."""
    from iscr_fusion.estimation.static import solve_shapes
    samples = _samples(iscr, 40, seed=5)
    cold, warm = solve_shapes(iscr, samples), solve_shapes(iscr, samples, warm=True)
    for a, b in zip(cold, warm):
        assert a.converged and b.converged
        assert np.abs(a.state - b.state).max() < 1e-6
        assert np.linalg.norm(iscr.tip(a.mean)[:3, 3] - iscr.tip(b.mean)[:3, 3]) < 1e-7


def test_the_static_run_leaves_out_a_stuck_string(iscr):
    """``run_static`` runs the estimate-free fault tests (stuck, at the bound) over the messages
    and leaves the isolated sensor out of the samples, naming it."""
    from iscr_fusion.estimation.replay import run_static
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.simulation.simulate import simulate
    sim = simulate(iscr, duration=4.0, rate=50.0, seed=3, truth_motion="random_walk")
    msgs = sorted([Measurement(t, "strings", dict(d)) for t, d in sim.strings] +
                  [Measurement(t, "joints", dict(d)) for t, d in sim.joints], key=lambda m: (m.t_ns, m.kind != "strings"))
    t0 = msgs[0].t_ns
    held = next(m.readings["seg1/s1"] for m in msgs if m.kind == "strings" and m.t_ns - t0 >= 1e9)
    stuck = [Measurement(m.t_ns, m.kind, {**m.readings, "seg1/s1": held}) if m.kind == "strings" and
             m.t_ns - t0 >= 1e9 else m for m in msgs]
    clean, res = run_static(iscr, msgs), run_static(iscr, stuck)
    assert "isolated sensors" not in clean.info
    assert str(res.info["isolated sensors"]).startswith("seg1/s1 (stuck, from 1.0")
    truth = {int(t): T[:3, 3] for t, T in zip(sim.string_times, sim.truth_tip)}
    late = [k for k, t in enumerate(res.t_ns) if (t - t0) * 1e-9 > 1.2]
    err = np.mean([np.linalg.norm(iscr.tip(res.means[k][:iscr.state_size])[:3, 3] - truth[res.t_ns[k]]) for k in late])
    err_clean = np.mean([np.linalg.norm(iscr.tip(clean.means[k][:iscr.state_size])[:3, 3] - truth[clean.t_ns[k]])
                         for k in late])
    assert err < 2 * err_clean, (err, err_clean)
