"""The Kalman module's forms (estimation/kalman.py): against each other, filterpy and the textbook
formulas on random SPD inputs, and the RTS smoother against the brute-force joint Gaussian of a chain."""
from __future__ import annotations

import numpy as np
import pytest

from iscr_fusion.estimation.kalman import Update, joseph_update, predict, rts_step, simple_update


def spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


@pytest.mark.parametrize("n,m", [(5, 3), (12, 19), (28, 8)])
def test_joseph_and_simple_updates_equal_the_textbook_update(rng, n, m):
    for _ in range(5):
        x = rng.normal(size=n)
        P = spd(rng, n)
        H = rng.normal(size=(m, n))
        r = rng.uniform(0.01, 1.0, size=m)
        y = rng.normal(size=m)
        S = H @ P @ H.T + np.diag(r)
        K = P @ H.T @ np.linalg.inv(S)
        want_x, want_P = x + K @ y, (np.eye(n) - K @ H) @ P
        want_nis, want_logdet = y @ np.linalg.inv(S) @ y, np.linalg.slogdet(S)[1]
        for upd in (joseph_update(x, P, H, r, y), joseph_update(x, P, H, r, y, S.copy()), simple_update(x, P, H, r, y)):
            assert isinstance(upd, Update)
            assert np.allclose(upd.x, want_x, rtol=1e-10, atol=1e-12)
            assert np.allclose(upd.P, want_P, rtol=1e-9, atol=1e-12) and np.array_equal(upd.P, upd.P.T)
            assert np.isclose(upd.nis, want_nis, rtol=1e-10) and np.isclose(upd.log_det_s, want_logdet, rtol=1e-10)
            assert np.all(np.linalg.eigvalsh(upd.P) > 0)


def test_the_joseph_update_is_filterpys_arithmetic(rng):
    from filterpy.kalman import ExtendedKalmanFilter
    n, m = 15, 11
    for _ in range(5):
        x, P, H = rng.normal(size=n), spd(rng, n), rng.normal(size=(m, n))
        r, z, h = rng.uniform(0.01, 1.0, size=m), rng.normal(size=m), rng.normal(size=m)
        ekf = ExtendedKalmanFilter(dim_x=n, dim_z=m)
        ekf.x, ekf.P = x.copy(), P.copy()
        ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=np.diag(r))
        upd = joseph_update(x, P, H, r, z - h)
        assert np.allclose(upd.x, ekf.x, rtol=1e-10, atol=1e-12)
        assert np.allclose(upd.P, 0.5 * (ekf.P + ekf.P.T), rtol=1e-9, atol=1e-12)


def test_a_non_positive_definite_innovation_covariance_raises(rng):
    n, m = 4, 2
    P, H = spd(rng, n), rng.normal(size=(m, n))
    with pytest.raises(np.linalg.LinAlgError, match="innovation covariance"):
        joseph_update(np.zeros(n), P, H, np.ones(m), np.ones(m), S=-np.eye(m))
    with pytest.raises(np.linalg.LinAlgError, match="innovation covariance"):
        simple_update(np.zeros(n), -P, H, np.full(m, 1e-9), np.ones(m))


def test_predict_is_the_textbook_prediction(rng):
    n = 6
    x, P, Q, F = rng.normal(size=n), spd(rng, n), spd(rng, n, 1e-3), rng.normal(size=(n, n))
    xp, Pp = predict(x, P, F, Q)
    assert np.allclose(xp, F @ x) and np.allclose(Pp, F @ P @ F.T + Q) and np.array_equal(Pp, Pp.T)


def joint_posterior(m0, P0, Fs, Qs, Hs, Rs, zs):
    """The posterior of the whole chain ``x_0..x_K`` given every reading, by conditioning the joint
    Gaussian of states and readings (no recursion): mean (K+1, n) and covariance ((K+1) n, (K+1) n)."""
    n, K = len(m0), len(Hs)
    # x = A w with w = (x_0, w_1, .., w_K): x_k = F_k .. F_1 x_0 + sum_j F_k .. F_{j+1} w_j
    A = np.zeros((K * n, K * n))
    for k in range(K):
        for j in range(k + 1):
            T = np.eye(n)
            for i in range(j + 1, k + 1):
                T = Fs[i] @ T
            A[k * n:(k + 1) * n, j * n:(j + 1) * n] = T
    W = np.zeros((K * n, K * n))
    W[:n, :n] = P0
    for k in range(1, K):
        W[k * n:(k + 1) * n, k * n:(k + 1) * n] = Qs[k]
    mw = np.concatenate([m0, np.zeros((K - 1) * n)])
    mx, Cx = A @ mw, A @ W @ A.T
    rows = [len(z) for z in zs]
    Hb = np.zeros((sum(rows), K * n))
    at = 0
    for k, H in enumerate(Hs):
        Hb[at:at + rows[k], k * n:(k + 1) * n] = H
        at += rows[k]
    R = np.diag(np.concatenate(Rs))
    Czz = Hb @ Cx @ Hb.T + R
    G = Cx @ Hb.T @ np.linalg.inv(Czz)
    mean = mx + G @ (np.concatenate(zs) - Hb @ mx)
    return mean.reshape(K, n), Cx - G @ Hb @ Cx


@pytest.mark.parametrize("update", [joseph_update, simple_update])
@pytest.mark.parametrize("identity", [False, True])
def test_the_rts_smoother_equals_the_joint_gaussian_of_a_chain(rng, update, identity):
    """Forward (predict, update) and backward (rts_step) over a 5-state chain: every smoothed mean,
    covariance and neighbour cross-covariance equals the brute-force conditional of the joint Gaussian."""
    n, K = 4, 5
    m0, P0 = rng.normal(size=n), spd(rng, n)
    Fs = [np.eye(n) if identity else np.eye(n) + 0.1 * rng.normal(size=(n, n)) for _ in range(K)]
    Qs = [spd(rng, n, 0.05) for _ in range(K)]
    Hs = [rng.normal(size=(int(rng.integers(1, 4)), n)) for _ in range(K)]
    Rs = [rng.uniform(0.05, 0.5, size=len(H)) for H in Hs]
    zs = [rng.normal(size=len(H)) for H in Hs]
    x, P = m0, P0
    filt, pred = [], []
    for k in range(K):
        if k:
            x, P = predict(x, P, Fs[k], Qs[k])
        pred.append((x, P))
        upd = update(x, P, Hs[k], Rs[k], zs[k] - Hs[k] @ x)
        x, P = upd.x, upd.P
        filt.append((x, P))
    xs, Ps = [filt[-1][0]], [filt[-1][1]]
    cross = []
    for k in range(K - 2, -1, -1):
        (xf, Pf), (xp, Pp) = filt[k], pred[k + 1]
        FPf = Pf if identity else Fs[k + 1] @ Pf
        xk, Pk, Gt = rts_step(Pf, Pp, FPf, Ps[-1], xf, xp, xs[-1])
        cross.append(Ps[-1] @ Gt)  # Cov(x_{k+1}, x_k | z)
        xs.append(xk)
        Ps.append(Pk)
    xs, Ps, cross = xs[::-1], Ps[::-1], cross[::-1]
    mean, cov = joint_posterior(m0, P0, Fs, Qs, Hs, Rs, zs)
    for k in range(K):
        b = slice(k * n, (k + 1) * n)
        assert np.allclose(xs[k], mean[k], rtol=1e-9, atol=1e-11)
        assert np.allclose(Ps[k], cov[b, b], rtol=1e-9, atol=1e-11)
        if k:
            assert np.allclose(cross[k - 1], cov[b, (k - 1) * n:k * n], rtol=1e-9, atol=1e-11)
    _, covs_only, _ = rts_step(filt[0][1], pred[1][1], filt[0][1] if identity else Fs[1] @ filt[0][1], Ps[1])
    assert np.allclose(covs_only, Ps[0])
    assert rts_step(filt[0][1], pred[1][1], filt[0][1], Ps[1])[0] is None  # no means asked for
