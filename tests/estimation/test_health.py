"""Numerical health of the EKF at run time: covariances repaired and counted, a diverging filter
reported and re-initialised from the static solve, and no false alarm on a consistent filter."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from helpers import matched_recording
from iscr_fusion.estimation.health import HealthConfig, is_spd, repaired_covariance
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import Tracker, TrackerParams
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.simulation.simulate import simulate

RELEASE_S = 35.0
"""The fault: every string frozen from 5 s to 35 s (then released)."""
RECOVERY_S = 2.0


def test_repair_makes_a_covariance_spd_and_keeps_its_positive_part():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    P = A @ A.T + 1e-3 * np.eye(6)
    w, V = np.linalg.eigh(P)
    bad = (V * np.r_[-1e-3, w[1:]]) @ V.T  # one negative eigenvalue
    bad[0, 1] += 1e-9  # and a little asymmetry
    assert not is_spd(bad)
    fixed = repaired_covariance(bad)
    assert fixed is not None and is_spd(fixed) and np.allclose(fixed, fixed.T)
    wf = np.linalg.eigvalsh(fixed)
    assert np.allclose(wf[1:], w[1:], rtol=1e-6) and 0 < wf[0] < 1e-9
    assert repaired_covariance(np.full((3, 3), np.nan)) is None


def test_a_broken_covariance_is_repaired_and_counted(iscr):
    tr = Tracker(iscr)
    _, zs, ts = matched_recording(iscr, 3, 0.02, seed=2)
    tr.fuse(Measurement(ts[0], "strings", zs[0]))
    P = tr.ekf.P.copy()
    w, V = np.linalg.eigh(P)
    tr.ekf.P = (V * np.r_[-abs(w[0]) - 1e-6, w[1:]]) @ V.T  # indefinite, as rounding can leave it
    tr.health.innovation(np.zeros(0), np.zeros((0, 0)))  # no readings pending
    est = tr.health.after(Measurement(ts[0], "strings", zs[0]), tr._estimate(ts[0]))
    assert is_spd(tr.ekf.P) and tr.counts["covariance_repairs"] == 1 and is_spd(est.cov)
    assert tr.health.events[-1][1] == "covariance repaired"


def test_a_non_finite_state_is_re_initialised_from_the_static_solve(iscr):
    tr = Tracker(iscr)
    xs, zs, ts = matched_recording(iscr, 5, 0.02, seed=3)
    for t, z in zip(ts[:3], zs[:3]):
        tr.fuse(Measurement(t, "strings", z))
    tr.ekf.x[2] = np.nan
    est = tr.fuse(Measurement(ts[3], "strings", zs[3]))
    assert np.all(np.isfinite(tr.ekf.x)) and np.all(np.isfinite(est.mean)) and is_spd(tr.ekf.P)
    assert tr.counts["reinitialised"] == 1 and "non-finite state" in tr.health.events[-1][1]
    assert tr.t_ns == ts[3]  # time goes on: an older message is still refused
    with pytest.warns(RuntimeWarning, match="older than the last one"):
        assert tr.fuse(Measurement(ts[2], "strings", zs[2])).refused


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy, on the NaN state
@pytest.mark.parametrize("params", [TrackerParams(gate=None), TrackerParams(gate=None, iterations=3)])
def test_a_non_finite_state_without_the_gate_is_not_updated_and_re_initialised(iscr, params):
    """Without the gate nothing rejects the NaN innovations: filterpy's update refuses the non-finite
    ``S`` (scipy), the tracker leaves the state to the health check, which re-initialises it."""
    tr = Tracker(iscr, params)
    _, zs, ts = matched_recording(iscr, 5, 0.02, seed=3)
    for t, z in zip(ts[:3], zs[:3]):
        tr.fuse(Measurement(t, "strings", z))
    tr.ekf.P[1, 1] = np.inf
    tr.ekf.x[2] = np.nan
    est = tr.fuse(Measurement(ts[3], "strings", zs[3]))
    assert tr.counts["reinitialised"] == 1 and np.all(np.isfinite(est.mean)) and is_spd(tr.ekf.P)
    est = tr.fuse(Measurement(ts[4], "strings", zs[4]))
    assert est.nis is not None and np.all(np.isfinite(est.mean))


def test_a_consistent_filter_never_diverges_or_needs_repair(tame):
    xs, zs, ts = matched_recording(tame, 1500, 0.02, seed=4)
    res = run_tracker(tame, [Measurement(t, "strings", z) for t, z in zip(ts, zs)])
    assert "diverged" not in res.counts and "covariance_repairs" not in res.counts


@pytest.fixture(scope="module")
def frozen_fault(iscr):
    """A 45 s recording (random-walk truth, 20 Hz) and the same with every string frozen for 30 s."""
    sim = simulate(iscr, duration=45.0, rate=20.0, seed=3, truth_motion="random_walk")
    msgs = sorted([Measurement(t, "strings", dict(d)) for t, d in sim.strings] +
                  [Measurement(t, "joints", dict(d)) for t, d in sim.joints], key=lambda m: (m.t_ns, m.kind != "strings"))  # as the bag reader orders them
    t0 = int(sim.string_times[0])
    start, end = t0 + 5_000_000_000, t0 + int(RELEASE_S * 1e9)
    frozen = next(m.readings for m in msgs if m.kind == "strings" and m.t_ns >= start)
    faulty = [Measurement(m.t_ns, m.kind, dict(frozen)) if m.kind == "strings" and start <= m.t_ns < end
              else copy.copy(m) for m in msgs]
    truth = {int(t): T[:3, 3] for t, T in zip(sim.string_times, sim.truth_tip)}

    def errors(res):
        n = res.n_q
        t = (np.array(res.t_ns) - t0) * 1e-9
        return t, np.array([np.linalg.norm(iscr.tip(x[:n])[:3, 3] - truth[k]) for k, x in zip(res.t_ns, res.means)])
    return msgs, faulty, errors


def test_a_frozen_strings_fault_recovers_to_its_clean_error_within_2_s(iscr, frozen_fault):
    msgs, faulty, errors = frozen_fault
    t, clean = errors(run_tracker(iscr, msgs))
    healed = run_tracker(iscr, faulty)
    plain = run_tracker(iscr, faulty, TrackerParams(health=HealthConfig(reinitialise=False)))
    _, e = errors(healed)
    _, e_plain = errors(plain)
    after = t >= RELEASE_S + RECOVERY_S
    close = np.abs(e - clean) <= np.maximum(1e-3, 0.25 * clean)
    print(f"\nfrozen strings 5-35 s: tip error 2 s after the release {1e3 * e[after][0]:.1f} mm "
          f"(clean {1e3 * clean[after][0]:.1f} mm; without re-initialisation {1e3 * e_plain[after][0]:.1f} mm); "
          f"counts {healed.counts}")
    assert healed.counts.get("diverged", 0) >= 1 and healed.counts.get("reinitialised", 0) >= 1
    assert "re-initialised from the static solve" in str(healed.info["numerical health"])  # in the summary
    assert close[after].all(), (t[after][~close[after]][:5], e[after][~close[after]][:5])
    assert e[(t > 4) & (t < 5)].max() < 0.02  # the clean part before the fault is untouched
    # the gate alone cannot do it: without re-initialisation the error 2 s after the release is far off
    assert e_plain[after][0] > 3 * clean[after][0]
