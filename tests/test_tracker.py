"""Online EKF: consistency, gating, faults, and the live UDP path."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from conftest import chi2_band, matched_recording
from iscr_fusion.bag import read_for_robot
from iscr_fusion.live import LiveReceiver, encode_packet, recording_packets, send_packets
from iscr_fusion.pipeline import run_tracker
from iscr_fusion.simulate import simulate, write_simulation
from iscr_fusion.tracker import Tracker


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


def tip_rms(robot, res, sim):
    err = [np.linalg.norm(robot.tip(x[: robot.state_size])[:3, 3] - T[:3, 3]) for x, T in zip(res.means, sim.truth_tip)]
    return float(np.sqrt(np.mean(np.square(err))))


def run(robot, sim, tmp_path, name, **kw):
    write_simulation(sim, tmp_path / name)
    return run_tracker(robot, read_for_robot(tmp_path / name, robot), **kw)


def test_gating_limits_the_damage_of_outliers(iscr, tmp_path):
    clean = simulate(iscr, duration=10.0, rate=50.0, seed=5)
    dirty = simulate(iscr, duration=10.0, rate=50.0, seed=5, outlier_rate=0.02)
    assert dirty.counts["outliers"] > 100
    e_clean = tip_rms(iscr, run(iscr, clean, tmp_path, "c"), clean)
    gated = run(iscr, dirty, tmp_path, "d")
    e_gated = tip_rms(iscr, gated, dirty)
    e_open = tip_rms(iscr, run(iscr, dirty, tmp_path, "d2", gate=None), dirty)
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
    from iscr_fusion.basis import constant_curvature_coefficients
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


def test_live_udp_matches_bag_replay(iscr, tmp_path):
    sim = simulate(iscr, duration=2.0, rate=50.0, seed=8, dropout_rate=0.02)
    write_simulation(sim, tmp_path / "b")
    rec = read_for_robot(tmp_path / "b", iscr)
    replay = run_tracker(iscr, rec)
    rx = LiveReceiver(iscr, "127.0.0.1", 0)
    packets = recording_packets(iscr, rec)
    good = packets[0]
    junk = [b"hello", good[:-1], good[:-4] + b"\x00\x00\x00\x00", b"XXXX" + good[4:],
            encode_packet(1, 0, 5, [0.0] * 3)]
    mixed = packets[:10] + junk + packets[10:]
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", rx.run(max_packets=len(mixed), idle_timeout=5.0)))
    th.start()
    send_packets(mixed, "127.0.0.1", rx.port)
    th.join(30)
    live = box["res"]
    assert rx.counts["malformed"] == len(junk) and rx.counts["packets"] == len(mixed)
    assert live.t_ns == replay.t_ns
    assert np.allclose(np.array(live.means), np.array(replay.means), atol=1e-12, rtol=0)
    assert np.allclose(np.array(live.covs), np.array(replay.covs), atol=1e-15, rtol=1e-9)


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
