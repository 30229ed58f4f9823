"""Tip and backbone covariances: first order against the unscented transform, and the segments'
axial strains stretching the outputs (estimation.propagate)."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import central_difference as fd
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.propagate import propagate, propagate_state, strain_columns, stretch_jacobians
from iscr_fusion.estimation.tracker import Tracker, TrackEstimate

PPS = 5


@pytest.fixture()
def bent(iscr, rng):
    layout = StateLayout(iscr)
    x = np.zeros(layout.size)
    n = iscr.state_size
    x[:n] = rng.normal(scale=2.0, size=n)
    x[:3] = [0.2, -0.1, 0.3]
    x[n:] = [-3e-4, 2e-4]
    A = rng.normal(size=(layout.size, layout.size))
    P = A @ A.T * 1e-3
    P[n:, :] *= 1e-3
    P[:, n:] *= 1e-3
    return layout, x, P


def test_a_straight_robot_stretched_by_its_strains_is_longer_by_eps_l(iscr):
    layout = StateLayout(iscr)
    x = np.zeros(layout.size)
    x[-2:] = [1e-3, -2e-3]
    (est,) = propagate(iscr, [0], x[None], np.eye(layout.size)[None] * 1e-8, iscr.state_size, PPS, "linear",
                       strain_columns(iscr, layout.names))
    straight = iscr.tip(iscr.zero_state())
    assert np.isclose(est.tip[2, 3] - straight[2, 3], 1e-3 * 0.25 - 2e-3 * 0.20, rtol=0, atol=1e-12)
    assert np.allclose(est.tip[:3, :3], straight[:3, :3])
    # the base of the second segment moves with the first segment's strain only
    F = iscr.backbone(iscr.zero_state(), PPS)
    assert np.isclose(est.backbone[PPS, 2, 3] - F[PPS, 2, 3], 1e-3 * 0.25, atol=1e-12)


def test_the_strain_columns_are_the_derivatives_of_the_stretched_outputs(iscr, bent):
    layout, x, P = bent
    n = iscr.state_size
    cols = strain_columns(iscr, layout.names)
    assert cols == [(0, n), (1, n + 1)]

    def positions(v):
        (e,) = propagate(iscr, [0], v[None], P[None], n, PPS, "linear", cols)
        return np.concatenate([e.tip[:3, 3], e.backbone[:, :3, 3].ravel()])

    Gt, Gb = stretch_jacobians(iscr, iscr.backbone(x[:n], PPS)[None], [0, 1])
    numeric = fd(positions, x)[:, n:]
    assert np.allclose(numeric, np.concatenate([Gt[0], Gb[0].reshape(-1, 2)]), rtol=0, atol=1e-8)


@pytest.mark.parametrize("with_strain", [False, True])
def test_unscented_equals_first_order_for_a_small_covariance(iscr, bent, with_strain):
    layout, x, P = bent
    n = iscr.state_size
    P = P * 1e-6
    part = (x[n:], P[n:, n:], P[:n, n:], [0, 1]) if with_strain else None
    T1, C1, F1, B1 = propagate_state(iscr, x[:n], P[:n, :n], PPS, "linear", part)
    T2, C2, F2, B2 = propagate_state(iscr, x[:n], P[:n, :n], PPS, "unscented", part)
    assert np.allclose(T1, T2, rtol=0, atol=1e-12) and np.allclose(F1, F2, rtol=0, atol=1e-12)
    assert np.abs(C2 - C1).max() < 1e-3 * np.abs(C1).max()
    assert np.abs(B2 - B1).max() < 1e-3 * np.abs(B1).max()
    for C in (C1, C2):
        assert np.all(np.linalg.eigvalsh(C[:3, :3]) > 0)


def test_the_trackers_estimate_is_stretched_like_the_written_one(iscr, bent):
    layout, x, P = bent
    n = iscr.state_size
    cols = Tracker(iscr).strain
    est = TrackEstimate(t_ns=0, mean=x, cov=P, robot=iscr, n_q=n, strain=cols)
    (written,) = propagate(iscr, [0], x[None], P[None], n, PPS, "linear", cols)
    assert np.allclose(est.tip, written.tip, rtol=0, atol=1e-14)
    assert np.allclose(est.tip_cov, written.tip_cov, rtol=1e-12, atol=1e-18)
    F, Fc = est.backbone(PPS)
    assert np.allclose(F, written.backbone, rtol=0, atol=1e-14) and np.allclose(Fc, written.backbone_cov, atol=1e-18)
    plain = TrackEstimate(t_ns=0, mean=x, cov=P, robot=iscr, n_q=n)
    assert np.abs(plain.tip[:3, 3] - est.tip[:3, 3]).max() > 1e-5  # the strain moved the tip


def test_the_strains_need_both_ends_of_every_segment(iscr, bent):
    layout, x, P = bent
    n = iscr.state_size
    cols = strain_columns(iscr, layout.names)
    with pytest.raises(ValueError, match="points_per_segment must be >= 2"):
        propagate(iscr, [0], x[None], P[None], n, 1, "linear", cols)
    (plain,) = propagate(iscr, [0], x[None], P[None], n, 1, "linear")  # without strains: as before
    assert plain.backbone.shape == (2, 4, 4)


def test_the_static_solve_keeps_its_strains_and_its_outputs_stretch(iscr):
    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.replay import run_static
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.simulation.simulate import simulate
    sim = simulate(iscr, duration=0.5, rate=10.0, seed=1)
    ms = [Measurement(t, "strings", d) for t, d in sim.strings] + [Measurement(t, "joints", d) for t, d in sim.joints]
    res = run_static(iscr, sorted(ms, key=lambda m: m.t_ns))
    assert res.state_names[-2:] == ["seg1/strain", "seg2/strain"] and len(res.means[0]) == iscr.state_size + 2
    for est, x in zip(to_estimates(iscr, res, PPS), res.means):
        F = iscr.backbone(x[: iscr.state_size], PPS)[None]
        Gt, _ = stretch_jacobians(iscr, F, [0, 1])
        assert np.allclose(est.tip[:3, 3], iscr.tip(x[: iscr.state_size])[:3, 3] + Gt[0] @ x[-2:], atol=1e-14)
