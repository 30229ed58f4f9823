"""Online EKF: consistency, gating, faults."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import chi2_band, matched_recording, tame_description, tip_rms
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import Tracker
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.simulation.simulate import simulate


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_nees_and_nis_inside_95_percent_bands(tame, motion):
    xs, zs, ts = matched_recording(tame, 1000, 0.02, seed=11, motion=motion)
    tr = Tracker(tame, motion=motion, gate=None)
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
            tr = Tracker(robot, motion=motion, gate=None)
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
    return run_tracker(robot, read_for_robot(tmp_path / name, robot).measurements, **kw)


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
    with pytest.warns(RuntimeWarning, match="older"):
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
        tr = Tracker(single, iterations=it, gate=None)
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
    tr = Tracker(iscr, gate=None)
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
        tr = Tracker(single, tendon_bias=bias)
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


def test_joseph_update_is_filterpys(tame, rng):
    """The update arithmetic written out in the tracker equals filterpy's ExtendedKalmanFilter.update."""
    from filterpy.kalman import ExtendedKalmanFilter

    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    from iscr_fusion.estimation.tracker import joseph_update
    layout = StateLayout(tame, tendon_bias=True)
    suite = SensorSuite(layout)
    n = layout.size
    for _ in range(5):
        x = rng.normal(scale=0.5, size=n)
        A = rng.normal(size=(n, n))
        P = A @ A.T * 0.1 + np.eye(n) * 1e-3
        z, ev = suite.evaluate(x, {k: v + 1e-3 * rng.normal() for k, v in suite.predict(x).items()})
        ekf = ExtendedKalmanFilter(dim_x=n, dim_z=len(z))
        ekf.x, ekf.P = x.copy(), P.copy()
        ekf.update(z, HJacobian=lambda _x: ev.H, Hx=lambda _x: ev.h, R=ev.R)
        PHt = P @ ev.H.T
        S = ev.H @ PHt + ev.R
        xn, Pn, nis = joseph_update(x, P, ev.H, PHt, S, z - ev.h, ev.sigma**2)
        assert np.allclose(xn, ekf.x, rtol=0, atol=1e-12 * np.abs(x).max())
        assert np.allclose(Pn, 0.5 * (ekf.P + ekf.P.T), rtol=1e-9, atol=1e-12 * np.abs(P).max())
        assert np.isclose(nis, ekf.y @ np.linalg.solve(ekf.S, ekf.y), rtol=1e-10)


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
