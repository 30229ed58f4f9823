"""The batched smoother and the per-factor graph (gtsam CustomFactors) evaluate the same whitened rows
(``factor_rows``): equal linearisations, costs, optimum, marginals and residuals on random states and
recordings, plain, Huber and Cauchy, with and without the conditioning prior; and the shared rows
are gtsam's own whitening of the textbook factors."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from iscr_fusion.estimation.factor_rows import (
    MIN_DT,
    ROBUST_K,
    measurement_rows,
    prior_matrices,
    prior_residual,
    process_jacobians,
    process_matrices,
    process_residual,
    robust_loss,
)
from iscr_fusion.estimation.models import SensorSuite, StateLayout
from iscr_fusion.estimation.smoother import Smoother, X
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.simulation.simulate import simulate
from smoothing_testing import marginals, optimize, per_factor_graph, values_of, whitened_residuals


def strings_only(measurements):
    """The recording without its tendon readings: the strings leave a direction unobserved."""
    return [m if m.kind == "strings" else Measurement(m.t_ns, m.kind, {k: v for k, v in m.readings.items()
                                                                       if "/t" not in k})
            for m in measurements]


@pytest.fixture(scope="module")
def recordings(iscr, tmp_path_factory):
    """Short recordings with dropouts and outliers, joints at another rate (joints between states)."""
    out = {}
    for seed in (21, 22):
        sim = simulate(iscr, duration=1.5, rate=20.0, joint_rate=13.0, seed=seed, dropout_rate=0.05,
                       outlier_rate=0.02)
        path = tmp_path_factory.mktemp("bg") / "rec"
        write_simulation(sim, path)
        ms = read_for_robot(path, iscr).measurements
        out[seed] = ms
        out[-seed] = strings_only(ms)
    return out


CASES = [("random_walk", False, None, 21), ("random_walk", True, "huber", 22), ("constant_velocity", False, "cauchy", 21),
         ("constant_velocity", True, None, 22), ("constant_velocity", False, None, -21),
         ("constant_velocity", True, "huber", -22), ("constant_velocity", False, "cauchy", -22)]
"""(motion, tendon bias, robust loss, recording): a negative recording is strings only (a conditioning prior)."""


def _close(a, b, rel=1e-10):
    return np.allclose(a, b, rtol=0, atol=rel * max(1.0, float(np.abs(b).max(initial=0.0))))


@pytest.mark.parametrize("motion,bias,robust,rec", CASES)
def test_batched_linearisation_equals_the_per_factor_one(iscr, recordings, motion, bias, robust, rec, rng):
    ms = recordings[rec]
    sm = Smoother(iscr, motion=motion, tendon_bias=bias, robust=robust)
    pf = per_factor_graph(sm, ms)
    graph = pf.graph
    problem = sm.batch_problem(ms)
    assert problem.times == pf.times and problem.n_factors == graph.size()
    assert (problem.conditioning is not None) == (rec < 0 and motion == "constant_velocity")
    n = sm.layout.size
    Xs = sm.initial_means(ms, pf.times) + rng.normal(scale=0.05, size=(len(pf.times), n))
    values = values_of(Xs)
    lin, cost = problem.linearize(Xs)
    assert np.isclose(cost, graph.error(values), rtol=1e-10, atol=0)
    A_rows, b_rows, r_rows, _ = problem.whitened_rows(Xs)
    rows = problem.rows
    # measurement factors: whitened errors and (robust-weighted) rows, factor by factor
    starts = np.searchsorted(rows.factor, np.arange(len(pf.measurement) + 1))
    for f, (idx, dof) in enumerate(pf.measurement):
        fac = graph.at(idx)
        sl = slice(starts[f], starts[f + 1])
        assert starts[f + 1] - starts[f] == dof
        k = rows.state[starts[f]]
        assert _close(r_rows[sl], fac.unwhitenedError(values))
        jf = fac.linearize(values)
        A, b = jf.jacobian()
        assert jf.keys() == [X(k)]
        assert _close(A_rows[sl], A) and _close(b_rows[sl], b)
    # the prior, the process links and the conditioning priors
    A, b = graph.at(0).linearize(values).jacobian()
    assert _close(problem.W0, A) and _close(lin.b0, b)
    links = 0
    for idx in range(graph.size()):
        fac = graph.at(idx)
        if len(fac.keys()) == 2:
            k = links = links + 1
            A, b = fac.linearize(values).jacobian()
            u = problem._link[k - 1]
            assert _close(A, np.hstack([problem._A_prev[u], problem._W[u]])) and _close(b, lin.b_proc[k - 1])
    assert links == len(pf.times) - 1
    assert len(pf.conditioned) == (len(pf.times) if problem.conditioning is not None else 0)
    for idx, k in pf.conditioned:
        A, b = graph.at(idx).linearize(values).jacobian()
        assert _close(A, problem.conditioning.C) and _close(b, lin.b_cond[k])
    # each state's compressed rows keep its normal equations
    for k in range(len(pf.times)):
        sl = slice(rows.state_start[k], rows.state_start[k + 1])
        Rk, dk = lin.R[k], lin.d[k]
        N = A_rows[sl].T @ A_rows[sl]  # entries up to ~1e7 (the strain columns): round-off relative to them
        assert np.allclose(Rk.T @ Rk, N, rtol=1e-10, atol=1e-13 * max(1.0, np.abs(N).max()))
        assert np.allclose(Rk.T @ dk, A_rows[sl].T @ b_rows[sl], rtol=1e-10, atol=1e-9)
    # the assembled linear system gives gtsam's Gauss-Newton step of the per-factor graph
    ref_delta = graph.linearize(values).optimize()
    step = problem.solve(lin, 0.0)
    assert np.allclose(step, np.array([ref_delta.at(X(j)) for j in range(len(pf.times))]), rtol=0,
                       atol=1e-8 * np.abs(step).max())


@pytest.mark.parametrize("motion,bias,robust,rec", [CASES[0], CASES[1], CASES[2], CASES[4], CASES[6]])
def test_batched_smoother_equals_the_per_factor_graph(iscr, recordings, motion, bias, robust, rec):
    """The per-factor graph, optimised by the same Levenberg-Marquardt loop from the same EKF start,
    with gtsam's marginals and residuals, gives the batched smoother's estimates."""
    ms = recordings[rec]
    sm = Smoother(iscr, motion=motion, tendon_bias=bias, robust=robust)
    res = sm.smooth(ms)
    pf = per_factor_graph(sm, ms)
    ref = optimize(pf, values_of(sm.initial_means(ms, pf.times)), sm.layout.size, robust=robust is not None)
    means = np.array([ref.values.atVector(k) for k in pf.keys])
    covs = np.array(marginals(ref.linear, ref.values, len(pf.times)))
    assert res.t_ns == pf.times
    assert ("conditioning" in res.info) == (pf.conditioning is not None)
    assert res.info["iterations"].startswith(f"{ref.iterations} ")
    assert np.allclose(np.array(res.means), means, rtol=0, atol=1e-9 * np.abs(means).max())
    assert np.allclose(np.array(res.covs), covs, rtol=1e-7, atol=1e-10 * np.abs(covs).max())
    assert np.allclose(np.array(res.nis), np.array(whitened_residuals(pf, ref.values)), rtol=1e-7, atol=1e-9)


def test_robust_losses_are_gtsams(rng):
    s = np.abs(rng.normal(scale=3.0, size=50))
    for kind, est in (("huber", gtsam.noiseModel.mEstimator.Huber.Create(ROBUST_K["huber"])),
                      ("cauchy", gtsam.noiseModel.mEstimator.Cauchy.Create(ROBUST_K["cauchy"]))):
        loss, w = robust_loss(kind, s)
        assert np.allclose(loss, [est.loss(x) for x in s], rtol=1e-14, atol=0)
        assert np.allclose(w, [est.weight(x) for x in s], rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="robust must be one of huber, cauchy"):
        robust_loss("tukey", s)


def _gtsam_rows(factor, values):
    A, b = factor.linearize(values).jacobian()
    return A, b


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_shared_rows_are_gtsams_whitening_of_the_textbook_factors(iscr, motion, rng):
    """``factor_rows`` whitens as gtsam's noise models do: the prior equals ``PriorFactorVector`` with
    ``Gaussian.Covariance(P0)``, the process ``x1 - F x0`` with ``Gaussian.Covariance(Q)`` (gtsam's
    ``BetweenFactorVector`` for the random walk), the readings ``h - z`` with ``Diagonal.Sigmas``."""
    layout = StateLayout(iscr, motion=motion, tendon_bias=True)
    n = layout.size
    x0, x1 = rng.normal(size=n), rng.normal(size=n)
    v = values_of(np.stack([x0, x1]))
    mu0, P0 = layout.prior()
    A, b = _gtsam_rows(gtsam.PriorFactorVector(X(0), mu0, gtsam.noiseModel.Gaussian.Covariance(P0)), v)
    m0, R0 = prior_matrices(layout)
    assert _close(A, R0) and _close(b, -prior_residual(m0, R0, x0))
    for dt in (0.03, 1e-3):
        F, Q = layout.process(dt)
        noise = gtsam.noiseModel.Gaussian.Covariance(Q)
        if motion == "random_walk":
            ref = gtsam.BetweenFactorVector(X(0), X(1), np.zeros(n), noise)
        else:
            def err(this, values, jac, F=F):
                if jac is not None:
                    jac[0], jac[1] = -F, np.eye(n)
                return values.atVector(X(1)) - F @ values.atVector(X(0))
            ref = gtsam.CustomFactor(noise, [X(0), X(1)], err)
        A, b = _gtsam_rows(ref, v)
        Fm, R = process_matrices(layout, dt)
        assert np.array_equal(Fm, F)
        A0, A1 = process_jacobians(Fm, R)
        scale = np.abs(A).max()
        assert np.allclose(np.hstack([A0, A1]), A, rtol=0, atol=1e-10 * scale)
        assert np.allclose(-process_residual(Fm, R, x0, x1), b, rtol=0, atol=1e-10 * max(scale, np.abs(b).max()))
    # equal stamps: the smallest step MIN_DT, whose constant-velocity Q (dt^3/3 ~ 3e-19 s^3) gtsam's
    # Gaussian.Covariance whitens wrongly (R Q R^T far from I); the shared R whitens it exactly
    F, R = process_matrices(layout, 0.0)
    Fmin, Qmin = layout.process(MIN_DT)
    assert np.array_equal(F, Fmin) and np.allclose(R @ Qmin @ R.T, np.eye(n), rtol=0, atol=1e-12)
    assert np.allclose(R, np.triu(R), rtol=0, atol=0)
    suite = SensorSuite(layout)
    for model in suite.models:
        names = model.names[::2]
        z = rng.normal(size=len(names)) * 1e-3
        sigma = model.sigma[model.indices(names)]

        def err(this, values, jac, model=model, names=names, z=z):
            ev = model.evaluate(values.atVector(X(0)), names)
            if jac is not None:
                jac[0] = ev.H
            return ev.h - z
        A, b = _gtsam_rows(gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sigma), [X(0)], err), v)
        ev = model.evaluate(x0, names)
        r, Aw = measurement_rows(ev.h, z, ev.H, sigma)
        assert _close(Aw, A) and _close(-r, b)


def test_batched_process_rows_per_link_equal_the_grouped_ones(iscr, rng):
    """A jittery clock (every step distinct) gathers each link's (F, R): the same rows as one per step."""
    from iscr_fusion.estimation import batch_graph
    layout = StateLayout(iscr, motion="constant_velocity")
    times = np.cumsum(rng.integers(10_000_000, 30_000_000, size=batch_graph.DISTINCT_STEPS + 20)).tolist()
    problem = batch_graph.BatchProblem(layout, SensorSuite(layout), times, [[] for _ in times])
    Xs = rng.normal(size=(len(times), layout.size))
    got = problem._process_rhs(Xs)
    want = np.stack([-process_residual(*process_matrices(layout, (t1 - t0) * 1e-9), x0, x1)
                     for t0, t1, x0, x1 in zip(times, times[1:], Xs, Xs[1:])])
    assert np.allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())
