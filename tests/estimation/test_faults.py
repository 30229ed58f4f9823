"""Sensor fault detection and isolation (issue 23): a stuck string and a string at its geometric
bound are isolated by name within 1 s, the estimate then is as good as without that string and its
covariance stays consistent; a clean recording isolates nothing; a sensor that recovers is
re-admitted; the re-initialisation uses only the healthy sensors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from helpers import chi2_band
from iscr_fusion.estimation.faults import (
    BOUND,
    INNOVATIONS,
    STUCK,
    FaultConfig,
    SensorFaultMonitor,
    normalised_innovations,
)
from iscr_fusion.estimation.models import SensorSuite, StateLayout
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import Tracker, TrackerParams
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.simulation.simulate import simulate

FAULT_S = 1.0
"""Every fault begins 1 s into the recording."""
SENSOR = "seg1/s1"


@pytest.fixture(scope="module")
def recording(iscr):
    """12 s at 50 Hz of the default robot, modal truth moving as the filter's random walk (the
    model matches: NEES is meaningful), the bag reader's message order."""
    sim = simulate(iscr, duration=12.0, rate=50.0, seed=3, truth_motion="random_walk")
    msgs = sorted([Measurement(t, "strings", dict(d)) for t, d in sim.strings] +
                  [Measurement(t, "joints", dict(d)) for t, d in sim.joints], key=lambda m: (m.t_ns, m.kind != "strings"))
    t0 = int(sim.string_times[0])
    truth = {int(t): T[:3, 3] for t, T in zip(sim.string_times, sim.truth_tip)}
    return msgs, t0, truth


def faulty(msgs, t0, name, kind, value=None, end_s=None):
    """``msgs`` with sensor ``name`` from :data:`FAULT_S` (to ``end_s``): ``stuck`` at its reading
    then, at ``value`` (``bound``), ``+value`` (``jump``) or left out (``drop``)."""
    out, held = [], None
    for m in msgs:
        r = dict(m.readings)
        dt = (m.t_ns - t0) * 1e-9
        if name in r and dt >= FAULT_S and (end_s is None or dt < end_s):
            if kind == "stuck":
                held = r[name] if held is None else held
                r[name] = held
            elif kind == "bound":
                r[name] = value
            elif kind == "jump":
                r[name] += value
            else:
                del r[name]
        out.append(Measurement(m.t_ns, m.kind, r))
    return out


def tip_stats(robot, res, truth):
    """Mean tip error [m] and the mean tip NEES (3 dof) every 10th estimate (0.2 s: the errors
    decorrelate within a few steps), with its 95% band, as tests/estimation/test_smoother.py does."""
    n = res.n_q
    err, nees = [], []
    for t, x, P in zip(res.t_ns, res.means, res.covs):
        T, J = robot.tip_and_jacobian(x[:n])
        Pp = (J @ P[:n, :n] @ J.T)[:3, :3]
        e = truth[t] - T[:3, 3]
        err.append(np.linalg.norm(e))
        nees.append(e @ np.linalg.solve(Pp, e))
    sub = np.array(nees[::10])
    lo, hi = chi2_band(3 * len(sub), len(sub))
    return float(np.mean(err)), float(sub.mean() / 3), (lo, hi)


@pytest.fixture(scope="module")
def without(iscr, recording):
    """The clean run without the faulty string from the fault on (the reference of the 1.5x aim)."""
    msgs, t0, truth = recording
    return tip_stats(iscr, run_tracker(iscr, faulty(msgs, t0, SENSOR, "drop")), truth)[0]


@pytest.mark.parametrize("kind", ["stuck", "bound"])
def test_a_faulty_string_is_isolated_by_name_and_the_estimate_stays_good(iscr, recording, without, kind):
    msgs, t0, truth = recording
    bound = SensorSuite(StateLayout(iscr)).bound[SENSOR]
    res = run_tracker(iscr, faulty(msgs, t0, SENSOR, kind, value=bound))
    plain = run_tracker(iscr, faulty(msgs, t0, SENSOR, kind, value=bound), TrackerParams(faults=FaultConfig(enabled=False)))
    mean, nees, (lo, hi) = tip_stats(iscr, res, truth)
    mean_off, nees_off, _ = tip_stats(iscr, plain, truth)
    text = str(res.info["isolated sensors"])
    print(f"\n{kind}: tip error {1e3 * mean:.2f} mm (without the string {1e3 * without:.2f} mm, no isolation "
          f"{1e3 * mean_off:.1f} mm), NEES/dof {nees:.2f} ({lo:.2f}..{hi:.2f}; no isolation {nees_off:.0f}); {text}")
    assert text.startswith(f"{SENSOR} ({STUCK if kind == 'stuck' else BOUND}, from ")  # named in the summary
    assert "diverged" not in res.counts and res.counts["isolated"] > 500
    tr_iso = [p for p in _isolations(iscr, msgs, t0, kind, bound)]
    assert [p.name for p in tr_iso] == [SENSOR] and tr_iso[0].end_ns is None
    assert 0 <= (tr_iso[0].start_ns - t0) * 1e-9 - FAULT_S <= 1.0  # within 1 s
    assert mean <= 1.5 * without
    assert lo < nees < hi
    assert mean_off > 10 * mean  # the fault matters: without isolation the estimate is ruined


def _isolations(robot, msgs, t0, kind, value):
    from iscr_fusion.estimation.online import OnlineSession
    s = OnlineSession(robot, keep=False)
    for _ in s.run(faulty(msgs, t0, SENSOR, kind, value=value)):
        pass
    return s.tracker.faults.intervals()


def test_a_clean_recording_isolates_nothing(iscr, recording):
    msgs, _, _ = recording
    for params in (TrackerParams(), TrackerParams(motion="constant_velocity"), TrackerParams(adaptive=True)):
        res = run_tracker(iscr, msgs, params)
        assert "isolated" not in res.counts and "isolated sensors" not in res.info


def test_a_stuck_string_is_re_admitted_when_it_moves_again(iscr, recording):
    """Stuck from 1 s to 4 s: isolated, then re-admitted once a whole window has passed both tests
    at the re-admission level (the hysteresis of estimation.faults: within 2 windows of readings)."""
    msgs, t0, _ = recording
    tr = Tracker(iscr)
    for m in faulty(msgs, t0, SENSOR, "stuck", end_s=4.0):
        tr.fuse(m)
    (iso,) = tr.faults.intervals()
    assert iso.name == SENSOR and iso.reason == STUCK and iso.end_ns is not None
    window_s = tr.faults.config.window / 50.0
    assert 4.0 < (iso.end_ns - t0) * 1e-9 <= 4.0 + 2 * window_s + 0.05
    assert SENSOR not in tr.faults.isolated


@pytest.mark.parametrize("kind", ["jump", "drift"])
def test_a_tendon_offset_is_isolated_by_its_innovations(iscr, recording, kind):
    """A tendon reading 6 sigma off from 1 s (a jump), or drifting away at 4 sigma per second: the
    innovation test isolates that tendon (the jump within 1 s, the drift within 2 s)."""
    msgs, t0, truth = recording
    name = "seg2/t3"
    tr = Tracker(iscr)
    if kind == "jump":
        bad = faulty(msgs, t0, name, "jump", value=6 * 0.0005)
    else:
        bad = [Measurement(m.t_ns, m.kind, {**m.readings, name: m.readings[name] + 4 * 0.0005 * max(
            0.0, (m.t_ns - t0) * 1e-9 - FAULT_S)}) if name in m.readings else m for m in msgs]
    for m in bad:
        tr.fuse(m)
    assert [(p.name, p.reason) for p in tr.faults.intervals()] == [(name, INNOVATIONS)]
    assert (tr.faults.intervals()[0].start_ns - t0) * 1e-9 - FAULT_S <= (1.0 if kind == "jump" else 2.0)


def test_the_re_initialisation_uses_only_healthy_sensors(iscr, recording):
    """With a string isolated at its bound, a broken state is re-initialised from the static solve
    of the other sensors: the tip lands near the truth (the bound reading would throw it far off)."""
    msgs, t0, truth = recording
    bound = SensorSuite(StateLayout(iscr)).bound[SENSOR]
    bad = faulty(msgs, t0, SENSOR, "bound", value=bound)
    tr = Tracker(iscr)
    k = next(i for i, m in enumerate(bad) if (m.t_ns - t0) * 1e-9 >= 3.0 and m.kind == "strings")
    for m in bad[:k]:
        tr.fuse(m)
    assert tr.faults.isolated == {SENSOR: BOUND}
    tr.ekf.x[3] = np.nan
    est = tr.fuse(bad[k])
    assert tr.counts["reinitialised"] == 1
    from iscr_fusion.estimation.static import solve_shape
    joints = next(m for m in reversed(bad[:k]) if m.kind == "joints").readings
    readings = {**joints, **bad[k].readings}
    healthy = solve_shape(iscr, {n: v for n, v in readings.items() if n != SENSOR})
    assert np.allclose(est.q, healthy.mean, rtol=0, atol=1e-12)  # the solve of the healthy sensors
    err = np.linalg.norm(iscr.tip(est.q)[:3, 3] - truth[bad[k].t_ns])
    err_bad = np.linalg.norm(iscr.tip(solve_shape(iscr, readings).mean)[:3, 3] - truth[bad[k].t_ns])
    assert err < 0.2 * err_bad, (err, err_bad)


def test_no_false_alarm_on_white_noise():
    """Healthy sensors of a consistent filter (readings that move with white noise, normalised
    innovations N(0, 1)): 20,000 windows-worth of messages and no isolation (each test's false-alarm
    probability per window is 1e-6)."""
    from helpers import ROBOTS
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOTS / "iscr.yaml")
    suite = SensorSuite(StateLayout(robot))
    mon = SensorFaultMonitor(suite)
    rng = np.random.default_rng(5)
    names = [n for m in suite.models if m.kind != "encoders" for n in m.names]
    sig = {n: s for m in suite.models for n, s in zip(m.names, m.sigma)}
    for k in range(20_000):
        z = {n: 0.001 * np.sin(0.01 * k) + rng.normal() * sig[n] for n in names}
        assert not mon.observe(k, z, names, rng.normal(size=len(names)))
    assert not mon.isolations


def test_the_tests_thresholds_are_the_chi_square_quantiles(iscr):
    mon = SensorFaultMonitor(SensorSuite(StateLayout(iscr)), FaultConfig(window=20, false_alarm=1e-6))
    assert mon._stuck_lo == pytest.approx(chi2.ppf(1e-6, 10))
    assert mon._innov_hi == pytest.approx(chi2.ppf(1 - 1e-6, 20))
    assert mon._stuck_ok > mon._stuck_lo and mon._innov_ok < mon._innov_hi  # the hysteresis
    with pytest.raises(ValueError):
        FaultConfig(window=7)
    with pytest.raises(ValueError):
        FaultConfig(false_alarm=0.1, readmit_level=0.01)


def test_normalised_innovations_are_standard_normal_and_point_at_an_offset():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6))
    S = A @ A.T + np.eye(6)
    L = np.linalg.cholesky(S)
    nu = np.array([normalised_innovations(L @ rng.normal(size=6), S) for _ in range(4000)])
    assert np.allclose(nu.var(axis=0), 1.0, atol=0.1)
    y = L @ rng.normal(size=6) + 40.0 * np.eye(6)[2]
    assert int(np.argmax(np.abs(normalised_innovations(y, S)))) == 2


@pytest.mark.parametrize("window", [None, pytest.param(2.0, marks=pytest.mark.slow)])
def test_the_smoother_leaves_out_the_isolated_string_over_its_period(iscr, recording, window):
    """The smoother's EKF pass isolates the stuck string; its factors are left out over that period
    (batch), or while the EKF beside the fixed-lag smoother isolates it: the smoothed tip is then as
    good as the smoother's without that string, and the sensor is named in ``info``."""
    from iscr_fusion.estimation.smoother import Smoother
    msgs, t0, truth = recording
    if window is not None:  # the fixed-lag smoother is slow: the first 5 s
        msgs = [m for m in msgs if m.t_ns - t0 < 5_000_000_000]
    sm = Smoother(iscr)

    def run(ms):
        return sm.smooth(ms) if window is None else sm.smooth_incremental(ms, window)
    res = run(faulty(msgs, t0, SENSOR, "stuck"))
    ref = run(faulty(msgs, t0, SENSOR, "drop"))
    assert str(res.info["isolated sensors"]).startswith(f"{SENSOR} (stuck, from 1.0")
    assert "isolated sensors" not in ref.info
    mean, _, _ = tip_stats(iscr, res, truth)
    mean_ref, _, _ = tip_stats(iscr, ref, truth)
    print(f"\nsmoother ({window}): tip error {1e3 * mean:.2f} mm, without the string {1e3 * mean_ref:.2f} mm")
    assert mean <= 1.5 * mean_ref


def test_the_commands_name_the_isolated_string(iscr, tmp_path, capsys):
    """Through the real command line: ``track``, ``smooth`` and ``static`` of a recording whose
    string is stuck from 1 s name it in a warning line on stderr (``--quiet`` too) and exit 0;
    the clean recording gives no such line."""
    from helpers import ROBOT
    from iscr_fusion.cli import main
    from iscr_fusion.io.bags import write_simulation
    sim = simulate(iscr, duration=4.0, rate=50.0, seed=3, truth_motion="random_walk")
    write_simulation(sim, tmp_path / "clean")
    t0 = sim.strings[0][0]
    held = next(d[SENSOR] for t, d in sim.strings if t - t0 >= 1e9)
    for t, d in sim.strings:
        if t - t0 >= 1e9:
            d[SENSOR] = held
    write_simulation(sim, tmp_path / "stuck")
    for cmd in ("track", "smooth", "static"):
        for rec in ("clean", "stuck"):
            capsys.readouterr()
            rc = main([cmd, str(tmp_path / rec), "--robot", ROBOT, "--out", str(tmp_path / f"{cmd}_{rec}"), "--quiet"])
            err = capsys.readouterr().err
            assert rc == 0
            if rec == "clean":
                assert "isolated" not in err, (cmd, err)
            else:
                assert f"warning: sensors isolated as faulty and left out of the estimate: {SENSOR} (stuck, from" \
                    in err, (cmd, err)
