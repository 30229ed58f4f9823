"""The batched linearisation of the smoother equals gtsam's per-factor one (CustomFactors), and the
batched smoother's result equals the per-factor graph optimised by the same loop."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from iscr_fusion.estimation.batch_graph import robust_loss
from iscr_fusion.estimation.optimizer import optimize
from iscr_fusion.estimation.smoother import Smoother, X
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.simulation.simulate import simulate


@pytest.fixture(scope="module")
def recording(iscr, tmp_path_factory):
    """A short recording with dropouts and outliers, joints at another rate (joints between states)."""
    sim = simulate(iscr, duration=1.5, rate=20.0, joint_rate=13.0, seed=21, dropout_rate=0.05, outlier_rate=0.02)
    path = tmp_path_factory.mktemp("bg") / "rec"
    write_simulation(sim, path)
    return read_for_robot(path, iscr).measurements


def values_of(Xs):
    v = gtsam.Values()
    for k, x in enumerate(Xs):
        v.insert(X(k), x)
    return v


@pytest.mark.parametrize("motion,bias,robust", [("random_walk", False, None), ("random_walk", True, "huber"),
                                                ("constant_velocity", False, "cauchy"),
                                                ("constant_velocity", True, None)])
def test_batched_linearisation_equals_the_per_factor_one(iscr, recording, motion, bias, robust, rng):
    sm = Smoother(iscr, motion=motion, tendon_bias=bias, robust=robust)
    graph, times, meas = sm.build_graph(recording)
    problem, times2 = sm.batch_problem(recording)
    assert times2 == times and problem.n_factors == graph.size()
    n = sm.layout.size
    Xs = sm.initial_means(recording, times) + rng.normal(scale=0.05, size=(len(times), n))
    values = values_of(Xs)
    lin, cost = problem.linearize(Xs)
    assert np.isclose(cost, graph.error(values), rtol=1e-10, atol=0)
    A_rows, b_rows, _, _ = problem.whitened_rows(Xs)
    rows = problem.rows
    # measurement factors: errors and Jacobians, unwhitened and whitened (robust-weighted)
    e, H = problem.residuals(Xs)
    starts = np.searchsorted(rows.factor, np.arange(len(meas) + 1))
    for f, (idx, dof) in enumerate(meas):
        fac = graph.at(idx)
        sl = slice(starts[f], starts[f + 1])
        assert starts[f + 1] - starts[f] == dof
        k = rows.state[starts[f]]
        assert np.allclose(e[sl], fac.unwhitenedError(values), rtol=0, atol=1e-10)
        jf = fac.linearize(values)
        A, b = jf.jacobian()
        assert jf.keys() == [X(k)]
        assert np.allclose(A_rows[sl], A, rtol=0, atol=1e-10 * max(1.0, np.abs(A).max()))
        assert np.allclose(b_rows[sl], b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))
        if robust is None:  # the unwhitened Jacobian rows, whitened by the factor's own sigmas
            assert np.allclose(H[sl] / rows.sigma[sl, None], A, rtol=0, atol=1e-10 * max(1.0, np.abs(A).max()))
    # the prior and the process factors
    A, b = graph.at(0).linearize(values).jacobian()
    assert np.allclose(problem.W0, A, rtol=0, atol=1e-10) and np.allclose(lin.b0, b, rtol=0, atol=1e-10)
    k = 1
    for idx in range(graph.size()):
        fac = graph.at(idx)
        if len(fac.keys()) != 2:
            continue
        A, b = fac.linearize(values).jacobian()
        u = problem._link[k - 1]
        ref = np.hstack([problem._A_prev[u], problem._W[u]])
        assert np.allclose(A, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
        assert np.allclose(b, lin.b_proc[k - 1], rtol=1e-10, atol=1e-10 * max(1.0, np.abs(b).max()))
        k += 1
    assert k == len(times)
    # each state's compressed rows keep its normal equations
    for k in range(len(times)):
        sl = slice(rows.state_start[k], rows.state_start[k + 1])
        Rk, dk = lin.R[k], lin.d[k]
        N = A_rows[sl].T @ A_rows[sl]  # entries up to ~1e7 (the strain columns): round-off relative to them
        assert np.allclose(Rk.T @ Rk, N, rtol=1e-10, atol=1e-13 * max(1.0, np.abs(N).max()))
        assert np.allclose(Rk.T @ dk, A_rows[sl].T @ b_rows[sl], rtol=1e-10, atol=1e-9)
    # the assembled linear system gives gtsam's Gauss-Newton step of the per-factor graph
    ref_delta = graph.linearize(values).optimize()
    step = problem.solve(lin, 0.0)
    assert np.allclose(step, np.array([ref_delta.at(X(j)) for j in range(len(times))]), rtol=0,
                       atol=1e-8 * np.abs(step).max())


def test_robust_losses_are_gtsams(rng):
    r = np.abs(rng.normal(scale=3.0, size=50))
    for kind, est in (("huber", gtsam.noiseModel.mEstimator.Huber.Create(1.345)),
                      ("cauchy", gtsam.noiseModel.mEstimator.Cauchy.Create(2.3849))):
        loss, w = robust_loss(kind, r)
        assert np.allclose(loss, [est.loss(x) for x in r], rtol=1e-14, atol=0)
        assert np.allclose(w, [est.weight(x) for x in r], rtol=1e-14, atol=0)


@pytest.mark.parametrize("robust", [None, "cauchy"])
def test_batched_smoother_equals_the_per_factor_graph(iscr, recording, robust):
    """The smoother's result is unchanged: the per-factor graph (CustomFactors), optimised by the
    same Levenberg-Marquardt loop, with gtsam's marginals and residuals, gives the same estimates."""
    sm = Smoother(iscr, robust=robust)
    res = sm.smooth(recording)
    graph, times, meas = sm.build_graph(recording)
    keys = [X(k) for k in range(len(times))]
    ref = optimize(graph, sm.initial_values(recording, times), keys, sm.layout.size, robust=robust is not None)
    means = np.array([ref.values.atVector(k) for k in keys])
    covs = np.array(sm.marginals(ref.linear, ref.values, len(times)))
    assert res.t_ns == times
    assert res.info["iterations"].startswith(f"{ref.iterations} ")
    assert np.allclose(np.array(res.means), means, rtol=0, atol=1e-9 * np.abs(means).max())
    assert np.allclose(np.array(res.covs), covs, rtol=1e-8, atol=1e-10 * np.abs(covs).max())
    nis = np.array(res.nis)
    assert np.allclose(nis, np.array(sm.whitened_residuals(graph, ref.values, meas)), rtol=1e-7, atol=1e-9)
