"""Online EKF: consistency, gating, faults."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import chi2_band, matched_recording, tame_description, tip_rms
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import OlderMessageWarning, Tracker, TrackerParams
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.simulation.simulate import simulate


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_nees_and_nis_inside_95_percent_bands(tame, motion):
    xs, zs, ts = matched_recording(tame, 1000, 0.02, seed=11, motion=motion)
    tr = Tracker(tame, TrackerParams(motion=motion, gate=None))
    nees, nis, dof = [], [], 0
    for x, z, t in zip(xs, zs, ts):
        est = tr.update(t, strings=z)
        e = est.mean - x
        nees.append(e @ np.linalg.solve(est.cov, e))
        nis.append(est.nis)
        dof += est.nis_dof
    n = tr.layout.size
    lo, hi = chi2_band(dof, len(nis))
    assert lo < np.sum(nis) / dof < hi
    sub = np.array(nees[::10])  # every 0.2 s: the estimation error decorrelates within a few steps
    lo, hi = chi2_band(n * len(sub), len(sub))
    assert lo < sub.mean() / n < hi, (sub.mean() / n, lo, hi)


def test_nees_and_nis_with_axial_strain_states_inside_95_percent_bands():
    """The model matches with the segments' axial strains in the state too (their prior, random walk
    and reading rows ``eps l(0)``): NIS and NEES pooled over four recordings inside their bands."""
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_dict(tame_description(strain=True))
    for motion in ("random_walk", "constant_velocity"):
        nees, nis, dof = [], 0.0, 0
        for seed in range(11, 15):
            xs, zs, ts = matched_recording(robot, 1000, 0.02, seed=seed, motion=motion)
            tr = Tracker(robot, TrackerParams(motion=motion, gate=None))
            assert list(tr.layout.strain_index) == ["seg1", "seg2"]
            for k, (x, z, t) in enumerate(zip(xs, zs, ts)):
                est = tr.update(t, strings=z)
                nis += est.nis
                dof += est.nis_dof
                if k % 10 == 0:
                    e = est.mean - x
                    nees.append(e @ np.linalg.solve(est.cov, e))
        n = tr.layout.size
        lo, hi = chi2_band(dof, 1)
        assert lo < nis / dof < hi, (motion, nis / dof, lo, hi)
        lo, hi = chi2_band(n * len(nees), len(nees))
        assert lo < np.mean(nees) / n < hi, (motion, np.mean(nees) / n, lo, hi)


def run(robot, sim, tmp_path, name, **kw):
    write_simulation(sim, tmp_path / name)
    return run_tracker(robot, read_for_robot(tmp_path / name, robot).measurements, TrackerParams(**kw))


def test_gating_limits_the_damage_of_outliers(iscr, tmp_path):
    clean = simulate(iscr, duration=10.0, rate=50.0, seed=5)
    dirty = simulate(iscr, duration=10.0, rate=50.0, seed=5, outlier_rate=0.02)
    assert dirty.counts["outliers"] > 100
    e_clean = tip_rms(iscr, run(iscr, clean, tmp_path, "c").means, clean.truth_tip)
    gated = run(iscr, dirty, tmp_path, "d")
    e_gated = tip_rms(iscr, gated.means, dirty.truth_tip)
    e_open = tip_rms(iscr, run(iscr, dirty, tmp_path, "d2", gate=None).means, dirty.truth_tip)
    assert e_gated < 1.5 * e_clean
    assert e_open > 2.0 * e_clean and e_open > 1.5 * e_gated
    assert gated.counts["rejected"] >= 0.8 * dirty.counts["outliers"]


def test_nan_readings_time_going_backwards_and_dropouts(tame):
    tr = Tracker(tame)
    xs, zs, ts = matched_recording(tame, 200, 0.02, seed=3)
    for z, t in zip(zs[:50], ts[:50]):
        tr.update(t, strings=z)
    bad = dict(zs[50]); bad["seg1/s1"] = float("nan"); bad["seg2/s2"] = float("inf")
    est = tr.update(ts[50], strings=bad)
    assert est.skipped == 2 and tr.counts["skipped"] == 2 and est.nis_dof == len(bad) - 2
    with pytest.warns(OlderMessageWarning, match="older"):
        back = tr.update(ts[10], strings=zs[10])
    assert back.refused and np.allclose(back.mean, est.mean) and back.t_ns == ts[50]
    # a long dropout: only encoders for 2 s, the shape covariance grows, then recovers
    sl = tame.slices["seg1"]
    before = np.trace(est.cov[sl, sl])
    joints_only = {n: zs[51][n] for n in ("j1", "j2", "j3")}
    mid = tr.update(ts[50] + 2_000_000_000, joints=joints_only)
    assert np.trace(mid.cov[sl, sl]) > 10 * before
    for z, t, x in zip(zs[52:80], ts[52:80], xs[52:80]):
        est = tr.update(t + 2_000_000_000, strings=z)
    assert np.trace(est.cov[sl, sl]) < 2 * before


def test_iterated_update_handles_a_large_jump(single):
    from iscr_fusion.kinematics.basis import constant_curvature_coefficients
    seg = single.segment("seg1")
    c = constant_curvature_coefficients(seg.modes, [0.0, np.deg2rad(100) / seg.length, 0.0])
    z = dict(zip(seg.strings.names, seg.string_readings(c)))
    errs = {}
    for it in (1, 8):
        tr = Tracker(single, TrackerParams(iterations=it, gate=None))
        est = tr.update(0, strings=z)
        errs[it] = np.abs(est.mean - c).max()
    assert errs[8] < 0.05 * errs[1]


def test_estimate_products(iscr):
    tr = Tracker(iscr)
    est = tr.update(0, strings={"seg1/s1": 0.001}, joints={"j1": 0.1})
    assert est.tip.shape == (4, 4) and est.tip_cov.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(est.tip_cov) > 0)
    F, C = est.backbone(11)
    assert F.shape == (22, 4, 4) and C.shape == (22, 3, 3)
    assert np.allclose(C, np.swapaxes(C, 1, 2))


def test_fuse_is_update_by_kind(iscr):
    a, b = Tracker(iscr), Tracker(iscr)
    for m in (Measurement(0, "strings", {"seg1/s1": 0.001}), Measurement(0, "joints", {"j1": 0.1, "seg1/t1": 1e-3}),
              Measurement(20_000_000, "strings", {"seg2/s2": -0.002})):
        ea = a.fuse(m)
        eb = b.update(m.t_ns, strings=m.readings if m.kind == "strings" else None,
                      joints=m.readings if m.kind == "joints" else None)
        assert np.array_equal(ea.mean, eb.mean) and np.array_equal(ea.cov, eb.cov) and ea.nis == eb.nis


def test_nis_is_the_prior_innovation_statistic(iscr):
    """NIS = y^T (H P^- H^T + R)^-1 y with the prior covariance (computed by the tracker, not read from filterpy)."""
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    tr = Tracker(iscr, TrackerParams(gate=None))
    x0, P0 = tr.layout.prior()
    z = {"seg1/s1": 0.001, "seg1/s2": -0.0005, "j1": 0.05}
    est = tr.update(0, strings=z)
    zz, ev = SensorSuite(StateLayout(iscr)).evaluate(x0, z)
    y = zz - ev.h
    assert np.isclose(est.nis, y @ np.linalg.solve(ev.H @ P0 @ ev.H.T + ev.R, y), rtol=1e-10)


def test_tendon_bias_states_absorb_a_drifting_bias(single):
    sim = simulate(single, duration=20.0, rate=50.0, seed=3, tendon_bias=True)
    events = sorted([(t, 0, d) for t, d in sim.strings] + [(t, 1, d) for t, d in sim.joints], key=lambda e: e[:2])
    out = {}
    for bias in (False, True):
        tr = Tracker(single, TrackerParams(tendon_bias=bias))
        for t, kind, d in events:
            est = tr.update(t, strings=d if kind == 0 else None, joints=d if kind == 1 else None)
        out[bias] = (tr, est)
    assert out[False][0].counts["rejected"] > 200  # a drifting bias is inconsistent with the model
    tr, est = out[True]
    assert tr.counts["rejected"] < 20
    idx = [tr.layout.bias_index[n] for n in sim.truth_bias]
    true_b = np.array([b[-1] for b in sim.truth_bias.values()])
    err = est.mean[idx] - true_b
    sd = np.sqrt(np.diag(est.cov)[idx])
    assert np.all(np.abs(err) < 4 * sd), (err, sd)
    assert np.abs(true_b).max() > 3 * sd.max()  # the bias was really there to find


def filterpy_update(x, P, H, h, R, z):
    """filterpy's ExtendedKalmanFilter.update called directly (1-D x and z, as the tracker keeps them)."""
    from filterpy.kalman import ExtendedKalmanFilter
    ekf = ExtendedKalmanFilter(dim_x=len(x), dim_z=len(z))
    ekf.x, ekf.P = x.copy(), P.copy()
    ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=R)
    assert ekf.x.shape == x.shape and ekf.y.shape == z.shape  # no (n, m) broadcast
    return ekf


def prior_of(tr, t):
    """The tracker's prior at ``t`` (its prediction), as copies."""
    tr.predict(t)
    return tr.ekf.x.copy(), tr.ekf.P.copy()


def assert_same_update(est, ekf, nis):
    x_scale = max(np.abs(ekf.x).max(), 1.0)
    assert np.allclose(est.mean, ekf.x, rtol=0, atol=1e-12 * x_scale), np.abs(est.mean - ekf.x).max()
    assert np.allclose(est.cov, 0.5 * (ekf.P + ekf.P.T), rtol=1e-9, atol=1e-15 * np.abs(ekf.P).max())
    assert np.isclose(est.nis, nis, rtol=1e-9)


def test_the_filtered_state_is_filterpys_update_of_the_stacked_model(iscr):
    """Plain updates: the tracker's posterior is filterpy's update of the prior with the message's
    stacked model (every reading; its NIS the prior innovation statistic)."""
    from iscr_fusion.estimation.models import SensorSuite
    tr = Tracker(iscr, TrackerParams(gate=None))
    suite = SensorSuite(tr.layout)
    _, zs, ts = matched_recording(iscr, 12, 0.02, seed=5)
    for k, (z, t) in enumerate(zip(zs, ts)):
        readings = {**z, "j1": 0.01 * k, "seg2/t3": 1e-4 * k}
        x, P = prior_of(tr, t)
        zz, ev = suite.evaluate(x, readings)
        ekf = filterpy_update(x, P, ev.H, ev.h, ev.R, zz)
        est = tr.update(t, strings=readings)
        S = ev.H @ P @ ev.H.T + ev.R
        assert_same_update(est, ekf, (zz - ev.h) @ np.linalg.solve(S, zz - ev.h))
        assert est.nis_dof == len(zz) and tr.ekf.x.ndim == 1


def test_a_gated_update_is_filterpys_update_of_the_kept_readings(iscr):
    """With the gate: the reading it rejects is left out, and the rest is filterpy's update."""
    from iscr_fusion.estimation.models import SensorSuite
    tr = Tracker(iscr)
    suite = SensorSuite(tr.layout)
    _, zs, ts = matched_recording(iscr, 30, 0.02, seed=6)
    for z, t in zip(zs[:20], ts[:20]):
        tr.update(t, strings=z)
    bad = dict(zs[20])
    bad["seg1/s2"] += 0.02  # 2 cm: far outside the gate
    x, P = prior_of(tr, ts[20])
    kept = {k: v for k, v in bad.items() if k != "seg1/s2"}
    zz, ev = suite.evaluate(x, kept)
    ekf = filterpy_update(x, P, ev.H, ev.h, ev.R, zz)
    est = tr.update(ts[20], strings=bad)
    assert est.rejected == ["seg1/s2"] and est.nis_dof == len(kept)
    S = ev.H @ P @ ev.H.T + ev.R
    assert_same_update(est, ekf, (zz - ev.h) @ np.linalg.solve(S, zz - ev.h))


def test_an_iterated_update_ends_with_filterpys_update_at_the_last_iterate(single):
    """IEKF: iterate ``x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i))``; the posterior is filterpy's
    update with ``H(x_i)`` and the prediction linearised at ``x_i``; the NIS is the prior's."""
    from iscr_fusion.estimation.models import SensorSuite
    from iscr_fusion.kinematics.basis import constant_curvature_coefficients
    seg = single.segment("seg1")
    c = constant_curvature_coefficients(seg.modes, [0.0, np.deg2rad(100) / seg.length, 0.0])
    readings = dict(zip(seg.strings.names, seg.string_readings(c)))
    tr = Tracker(single, TrackerParams(iterations=8, gate=None))
    suite = SensorSuite(tr.layout)
    x, P = prior_of(tr, 0)
    zz, ev = suite.evaluate(x, readings)
    y0, S0 = zz - ev.h, ev.H @ P @ ev.H.T + ev.R
    xi, evi, steps = x, ev, 0
    for _ in range(7):
        K = np.linalg.solve(evi.H @ P @ evi.H.T + ev.R, evi.H @ P).T
        xn = x + K @ (zz - evi.h - evi.H @ (x - xi))
        if np.max(np.abs(xn - xi)) < 1e-10:
            break
        xi, steps = xn, steps + 1
        _, evi = suite.evaluate(xi, readings)
    assert steps >= 3  # a large bend: the iterations really move
    ekf = filterpy_update(x, P, evi.H, evi.h + evi.H @ (x - xi), ev.R, zz)
    est = tr.update(0, strings=readings)
    assert_same_update(est, ekf, y0 @ np.linalg.solve(S0, y0))
    plain = filterpy_update(x, P, ev.H, ev.h, ev.R, zz)
    assert np.abs(est.mean - plain.x).max() > 1e3 * np.abs(est.mean - ekf.x).max()  # not the plain EKF's


def test_tracker_params_are_checked():
    for bad in ({"motion": "spline"}, {"gate": 1.0}, {"gate": 0.0}, {"iterations": 0}, {"iterations": 1.5}):
        with pytest.raises(ValueError):
            TrackerParams(**bad)
    assert Tracker.Params is TrackerParams and TrackerParams().gate is not None


def test_state_layout_full_pads_q_and_refuses_other_sizes(iscr):
    from iscr_fusion.estimation.models import StateLayout
    layout = StateLayout(iscr, "constant_velocity")
    q = np.arange(float(layout.n_q))
    full = layout.full(q)
    assert full.shape == (layout.size,) and np.array_equal(full[: layout.n_q], q) and not full[layout.n_q:].any()
    x = np.ones((3, layout.size))
    assert layout.full(x) is not None and np.array_equal(layout.full(x), x)
    for n in (layout.n_q - 1, layout.n_q + 1, layout.size + 1):
        with pytest.raises(ValueError, match=f"a state of {n} values"):
            layout.full(np.zeros(n))


def test_stacked_sensors_equal_every_model_stacked(iscr, rng):
    """One stacked evaluation of a message's readings equals each model's evaluate, stacked."""
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    for bias in (False, True):
        layout = StateLayout(iscr, tendon_bias=bias)
        suite = SensorSuite(layout)
        x = rng.normal(scale=2.0, size=layout.size)
        x[list(layout.strain_index.values())] = rng.normal(scale=1e-3, size=len(layout.strain_index))
        z = suite.predict(x)
        for names in (list(z), [n for n in z if "s" in n.split("/")[-1]], ["j2", "seg2/t1", "seg1/s3", "j1"]):
            groups = suite.split({n: z[n] for n in names}).groups
            h, H = suite.stacked(groups).evaluate(x)
            evs = [m.evaluate(x, nm) for m, nm, _ in groups]
            assert np.allclose(h, np.concatenate([e.h for e in evs]), rtol=0, atol=1e-15)
            assert np.allclose(H, np.vstack([e.H for e in evs]), rtol=0, atol=1e-14)
            assert suite.stacked(groups).names == [n for e in evs for n in e.names]


def test_an_ill_conditioned_innovation_covariance_is_counted_not_shown(iscr):
    """filterpy inverts S with scipy, which warns when S is ill-conditioned (a huge covariance against
    sensors of 1e-4 m): the tracker counts it and the health check answers it; no warning escapes."""
    import warnings
    _, zs, ts = matched_recording(iscr, 3, 0.02, seed=9)
    tr = Tracker(iscr, TrackerParams(gate=None))
    tr.reset(cov=3e9 * np.eye(tr.layout.size))  # (1e11 and more: S singular, the test below)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = tr.fuse(Measurement(ts[0], "strings", zs[0]))
    assert tr.counts["ill_conditioned"] == 1 and tr.counts["updates"] == 1 and np.all(np.isfinite(est.mean))
    assert "ill_conditioned" not in Tracker(iscr).counts  # counted only when it happens


def test_a_singular_innovation_covariance_skips_the_update_and_is_counted(iscr):
    """A covariance so large that scipy finds S singular: filterpy's update raises, the tracker skips it
    (counted), and while it stays so the health check re-initialises the filter from the static solve."""
    import warnings
    xs, zs, ts = matched_recording(iscr, 80, 0.02, seed=9)
    tr = Tracker(iscr, TrackerParams(gate=None))
    tr.reset(cov=1e14 * np.eye(tr.layout.size))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = tr.fuse(Measurement(ts[0], "strings", zs[0]))
        assert tr.counts["singular"] == 1 and est.nis is None and tr.counts["updates"] == 0
        for z, t in zip(zs[1:], ts[1:]):
            est = tr.fuse(Measurement(t, "strings", z))
    assert tr.counts["reinitialised"] >= 1 and tr.counts["updates"] > 0 and est.nis is not None
    assert np.abs(est.mean - xs[-1]).max() < 0.5
