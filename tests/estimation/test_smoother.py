"""Factor-graph smoother: factor Jacobians, linear-Gaussian exactness, consistency, robustness."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from gtsam.utils.numerical_derivative import numericalDerivative11, numericalDerivative21, numericalDerivative22

import factors
from helpers import SCENARIOS, chi2_band, matched_recording
from iscr_fusion.estimation.models import SensorSuite, StateLayout
from iscr_fusion.estimation.replay import run_static, run_tracker
from iscr_fusion.estimation.smoother import Smoother, X
from iscr_fusion.estimation.tracker import TrackerParams
from iscr_fusion.estimation.types import Measurement, sorted_by_time, strings_of
from iscr_fusion.estimation.weak import Conditioning
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.scenario import Scenario
from iscr_fusion.simulation.simulate import simulate


def msgs(path, robot):
    return read_for_robot(path, robot).measurements


def whitened(f, key, x):
    v = gtsam.Values()
    v.insert(key, x)
    return f.whitenedError(v)


@pytest.mark.parametrize("bias", [False, True])
def test_measurement_factor_jacobians_match_gtsam_numerical_derivative(single, iscr, bias, rng):
    for robot in (single, iscr):
        layout = StateLayout(robot, tendon_bias=bias)
        suite = SensorSuite(layout)
        for zero in (True, False):
            x = np.zeros(layout.size) if zero else rng.normal(scale=2.0, size=layout.size)
            for m in suite.models:
                names = m.names[::2] if len(m.names) > 1 else m.names
                f = factors.measurement_factor(m, X(3), names, rng.normal(size=len(names)) * 1e-3)
                v = gtsam.Values()
                v.insert(X(3), x)
                A = f.linearize(v).jacobian()[0]  # whitened
                An = numericalDerivative11(lambda xx: whitened(f, X(3), xx), x, 1e-6)
                assert A.shape == An.shape == (len(names), layout.size)
                assert np.allclose(A, An, rtol=1e-5, atol=1e-4 * np.abs(A).max())


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_process_and_prior_factor_jacobians(iscr, motion, rng):
    layout = StateLayout(iscr, motion=motion, tendon_bias=True)
    f = factors.process_factor(layout, X(0), X(1), 0.03)
    x0, x1 = rng.normal(size=layout.size), rng.normal(size=layout.size)

    def err(a, b):
        v = gtsam.Values(); v.insert(X(0), a); v.insert(X(1), b)
        return f.whitenedError(v)
    v = gtsam.Values(); v.insert(X(0), x0); v.insert(X(1), x1)
    J = f.linearize(v).jacobian()
    A0, A1 = J[0][:, :layout.size], J[0][:, layout.size:]
    assert np.allclose(A0, numericalDerivative21(err, x0, x1, 1e-6), atol=1e-4 * np.abs(A0).max())
    assert np.allclose(A1, numericalDerivative22(err, x0, x1, 1e-6), atol=1e-4 * np.abs(A1).max())
    F, Q = layout.process(0.03)
    d = x1 - F @ x0
    assert np.isclose(f.error(v), 0.5 * d @ np.linalg.solve(Q, d), rtol=1e-9)  # the whitened residual R d
    p = factors.prior_factor(layout, X(0))
    assert np.isclose(p.error(v), 0.5 * x0 @ np.linalg.solve(layout.prior()[1], x0), rtol=1e-9)
    Ap = p.linearize(v).jacobian()[0]
    assert np.allclose(Ap, numericalDerivative11(lambda xx: whitened(p, X(0), xx), x0, 1e-6), atol=1e-4 * np.abs(Ap).max())


def test_conditioning_factor_is_the_prior_along_its_directions(iscr, rng):
    layout = StateLayout(iscr, motion="constant_velocity")
    V = np.linalg.qr(rng.normal(size=(layout.size, 4)))[0]
    cond = Conditioning(V, np.array([0.5, 2.0, 1.0, 3.0]))
    f = factors.conditioning_factor(X(2), cond)
    x = rng.normal(size=layout.size)
    v = gtsam.Values(); v.insert(X(2), x)
    c = V.T @ x
    assert np.isclose(f.error(v), 0.5 * np.sum((c / cond.sigma) ** 2), rtol=1e-12)
    A = f.linearize(v).jacobian()[0]
    assert np.allclose(A, numericalDerivative11(lambda xx: whitened(f, X(2), xx), x, 1e-6), atol=1e-6 * np.abs(A).max())


def linear_robot() -> Robot:
    L = 0.25
    strings = [{"name": f"s{i}", "routing": "parallel", "radius": 0.01, "phase_deg": ph, "end": e, "sigma": 1e-4}
               for i, (ph, e) in enumerate([(0, L), (90, L), (180, L / 2), (270, L / 2), (0, L / 4), (90, L / 4)])]
    return Robot.from_dict({"name": "linear", "chain": [
        {"type": "revolute", "name": "j1", "axis": [0, 0, 1], "origin": [0, 0, 0.1, 0, 0, 0],
         "encoder_sigma": 1e-3, "process_sigma": 0.3, "prior_sigma": 0.5},
        {"type": "continuum", "name": "s", "length": L, "modes": [2, 2, 0], "prior_sigma": [4.0, 4.0, 1.0],
         "process_sigma": [2.0, 2.0, 1.0], "strings": strings}]})


def linear_recording(robot, steps=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.05, steps))
    layout = StateLayout(robot)
    suite = SensorSuite(layout)
    x = rng.normal(size=layout.size)
    meas = []
    for k in range(steps):
        if k:
            _, Q = layout.process(t[k] - t[k - 1])
            x = x + rng.normal(size=layout.size) * np.sqrt(np.diag(Q))
        z = suite.predict(x)
        tn = int(t[k] * 1e9)
        s = {n: z[n] + 1e-4 * rng.normal() for n in robot.segments[0].strings.names if rng.random() > 0.1}
        meas.append(Measurement(tn, "strings", s))
        meas.append(Measurement(tn, "joints", {"j1": z["j1"] + 1e-3 * rng.normal()}))
    return meas, t


def test_linear_gaussian_smoother_equals_kalman_rts(tmp_path):
    robot = linear_robot()
    from iscr_fusion.estimation.static import is_linear
    assert is_linear(robot.segments[0])
    rec, t = linear_recording(robot)
    res = Smoother(robot).smooth(rec)
    layout = StateLayout(robot)
    suite = SensorSuite(layout)
    n = layout.size
    mu0, P0 = layout.prior()
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.x, kf.P = mu0.copy(), P0.copy()
    Xs, Ps, Fs, Qs = [], [], [], []
    strings = strings_of(rec)
    joints = [m for m in rec if m.kind == "joints"]
    for k, (ms, mj) in enumerate(zip(strings, joints)):
        F, Q = layout.process(t[k] - t[k - 1]) if k else (np.eye(n), np.zeros((n, n)))
        kf.predict(F=F, Q=Q)
        z, ev = suite.evaluate(np.zeros(n), {**ms.readings, **mj.readings})  # H is constant: linear model
        kf.update(z, R=ev.R, H=ev.H)  # h(x) = H x exactly
        Xs.append(kf.x.copy()); Ps.append(kf.P.copy()); Fs.append(F); Qs.append(Q)
    xs, ps, _, _ = kf.rts_smoother(np.array(Xs), np.array(Ps), Fs, Qs)
    assert np.allclose(np.array(res.means), xs, atol=1e-8, rtol=0)
    assert np.allclose(np.array(res.covs), ps, atol=1e-8 * np.abs(ps).max(), rtol=1e-8)
    # the EKF's final filtered estimate is the smoother's final estimate
    ekf = run_tracker(robot, rec, TrackerParams(gate=None))  # the truth starts outside the gate of this tight prior
    assert np.allclose(ekf.means[-1], res.means[-1], atol=1e-8, rtol=0)
    assert np.allclose(ekf.covs[-1], res.covs[-1], rtol=1e-7, atol=1e-12)


def test_tip_nees_inside_band_on_matched_data(tame):
    xs, zs, ts = matched_recording(tame, 400, 0.02, seed=21)
    rec = [Measurement(t, "strings", z) for t, z in zip(ts, zs)]
    res = Smoother(tame).smooth(rec)
    nees = []
    for x, m, P in zip(xs, res.means, res.covs):
        n = tame.state_size
        T, J = tame.tip_and_jacobian(m[:n])
        Pp = (J @ P[:n, :n] @ J.T)[:3, :3]
        e = tame.tip(x)[:3, 3] - T[:3, 3]
        nees.append(e @ np.linalg.solve(Pp, e))
    sub = np.array(nees[::10])
    lo, hi = chi2_band(3 * len(sub), len(sub))
    assert lo < sub.mean() / 3 < hi, (sub.mean() / 3, lo, hi)


def tip_rms(robot, res, sim):
    from helpers import tip_rms as rms
    return rms(robot, res.means, sim.truth_tip)


@pytest.fixture(scope="module")
def cosserat_bag(iscr, tmp_path_factory):
    sim = simulate(iscr, duration=6.0, rate=25.0, seed=9, truth="cosserat",
                   scenario=Scenario.from_yaml(SCENARIOS / "tip_load.yaml"))
    d = tmp_path_factory.mktemp("cos")
    write_simulation(sim, d / "bag")
    return sim, d / "bag"


def test_cosserat_smoother_beats_the_static_solve(iscr, cosserat_bag):
    sim, path = cosserat_bag
    rec = msgs(path, iscr)
    e_smooth = tip_rms(iscr, Smoother(iscr).smooth(rec), sim)
    e_static = tip_rms(iscr, run_static(iscr, rec), sim)
    assert e_smooth < 0.7 * e_static, (e_smooth, e_static)


def test_robust_mode_with_outliers(iscr, tmp_path):
    clean = simulate(iscr, duration=6.0, rate=25.0, seed=12)
    dirty = simulate(iscr, duration=6.0, rate=25.0, seed=12, outlier_rate=0.02)
    write_simulation(clean, tmp_path / "c"); write_simulation(dirty, tmp_path / "d")
    e_clean = tip_rms(iscr, Smoother(iscr).smooth(msgs(tmp_path / "c", iscr)), clean)
    e_robust = tip_rms(iscr, Smoother(iscr, robust="huber").smooth(msgs(tmp_path / "d", iscr)), dirty)
    e_cauchy = tip_rms(iscr, Smoother(iscr, robust="cauchy").smooth(msgs(tmp_path / "d", iscr)), dirty)
    e_plain = tip_rms(iscr, Smoother(iscr).smooth(msgs(tmp_path / "d", iscr)), dirty)
    # Cauchy (redescending) keeps the error within 1.5x of the clean run; Huber bounds each
    # outlier's pull but, with 8 readings for 5 modes per segment (high leverage), cannot reject them
    assert e_cauchy < 1.5 * e_clean, (e_cauchy, e_clean)
    assert e_plain > 4 * e_clean
    assert e_robust < 0.5 * e_plain


def test_storages_give_the_same_estimates(iscr, tmp_path):
    sim = simulate(iscr, duration=2.0, rate=25.0, seed=13, joint_rate=10.0)
    out = {}
    for storage in ("mcap", "sqlite3", "ros1"):
        p = tmp_path / ("b.bag" if storage == "ros1" else f"b_{storage}")
        write_simulation(sim, p, storage=storage)
        out[storage] = Smoother(iscr).smooth(msgs(p, iscr))
    for s in ("sqlite3", "ros1"):
        assert np.array_equal(np.array(out[s].means), np.array(out["mcap"].means))
        assert np.array_equal(np.array(out[s].covs), np.array(out["mcap"].covs))


def test_fixed_lag_mode_is_close_to_batch(iscr, cosserat_bag):
    sim, path = cosserat_bag
    rec = msgs(path, iscr)
    batch = Smoother(iscr).smooth(rec)
    lag = Smoother(iscr).smooth_incremental(rec, 1.0)
    assert lag.t_ns == batch.t_ns
    e_b, e_l = tip_rms(iscr, batch, sim), tip_rms(iscr, lag, sim)
    assert e_l < 1.2 * e_b
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in lag.covs)


def test_a_reused_smoother_gives_what_a_fresh_one_gives(iscr):
    """A Smoother keeps nothing of a recording: smoothing A (strings only: a conditioning prior) first
    changes nothing of B (every sensor: none), batch or fixed lag, and leaves the Smoother as it was."""
    sim = simulate(iscr, duration=2.0, rate=20.0, seed=4)
    b = sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                       + [Measurement(t, "joints", d) for t, d in sim.joints])
    a = [m if m.kind == "strings" else Measurement(m.t_ns, m.kind, {k: v for k, v in m.readings.items() if "/t" not in k})
         for m in b]  # the tendons left out
    sm = Smoother(iscr, motion="constant_velocity")
    before = dict(vars(sm))
    runs = {"A": sm.smooth(a)}
    runs["B lag"] = sm.smooth_incremental(b, 1.0)  # right after A's batch run (which once left its prior set)
    runs["A lag"] = sm.smooth_incremental(a, 1.0)
    runs["B"] = sm.smooth(b)
    assert "conditioning" in runs["A"].info and "conditioning" in runs["A lag"].info
    assert vars(sm).keys() == before.keys() and all(vars(sm)[k] is v for k, v in before.items())
    fresh = {"B": Smoother(iscr, motion="constant_velocity").smooth(b),
             "B lag": Smoother(iscr, motion="constant_velocity").smooth_incremental(b, 1.0)}
    for name, res in fresh.items():
        again = runs[name]
        assert "conditioning" not in again.info
        assert again.t_ns == res.t_ns
        assert np.array_equal(np.array(again.means), np.array(res.means))
        assert np.array_equal(np.array(again.covs), np.array(res.covs))
        assert {k: v for k, v in again.info.items() if k != "time"} == {k: v for k, v in res.info.items() if k != "time"}
