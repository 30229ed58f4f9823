"""The smoothing problem linearised at every state at once, handed to gtsam as a linear system.

The factors are those of :mod:`factors` (the fixed-lag smoother uses them as gtsam
``CustomFactor`` s): a prior on ``x_0``, a process factor between consecutive states and, per
attached message, one measurement factor per model group (a segment's strings, its tendons, the
encoders).  Instead of one Python callback per factor, every measurement factor is a set of rows
of flat arrays (:class:`MeasurementRows`, built once) and each model is evaluated for all
states in one batched call (:meth:`~iscr_fusion.estimation.models.StringModel.evaluate_all`).

Whitened rows, as gtsam's ``NoiseModelFactor.linearize`` forms them (tested equal to it):

* measurement ``e = h(x) - z``, ``A = H / sigma``, ``b = -e / sigma``; with a robust loss
  ``rho`` the factor's rows are scaled by ``sqrt(w(|b|))`` (gtsam's block reweighting), and the
  factor costs ``rho(|b|)`` instead of ``|b|^2 / 2``;
* prior ``A = R_0``, ``b = -R_0 (x_0 - mu_0)`` with ``R_0^T R_0 = P_0^-1``;
* process ``A_0 = -R F``, ``A_1 = R``, ``b = -R (x_1 - F x_0)`` with ``R^T R = Q(dt)^-1``
  (``dt`` at least :data:`~iscr_fusion.estimation.kalman.MIN_DT`); ``R`` upper triangular, as gtsam's;
* conditioning prior (``factors.direction_prior_factor``, constant velocity with an unobserved
  direction): ``A = diag(1/sigma) V^T``, ``b = -A x_k`` at every state.

:meth:`BatchProblem.gaussian_graph` turns them into a ``gtsam.GaussianFactorGraph`` of one
``JacobianFactor`` per state (its measurement rows, compressed by a QR to at most ``n`` rows, and
the prior) and one per process link, which gtsam solves (and whose marginal covariances it gives).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from .._typing import Array, IntArray
from .kalman import MIN_DT
from .models import SensorSuite, StateLayout

I32 = NDArray[np.int32]

ROBUST_K = {"huber": 1.345, "cauchy": 2.3849}
"""95%-efficiency constants of the robust losses (as :mod:`factors.measurement`)."""
LINEARIZE_CHUNK = 4096
"""States evaluated per batched model call (bounds the temporary arrays)."""


def X(k: int) -> int:
    """gtsam key of state ``k``."""
    return int(gtsam.symbol("x", k))


def sqrt_information(cov: Array) -> Array:
    """gtsam's square-root information of a Gaussian noise model: the upper-triangular ``R`` with
    ``R^T R = cov^-1`` (the Cholesky factor of the information matrix)."""
    out: Array = np.linalg.cholesky(np.linalg.inv(cov)).T
    return out


def robust_loss(kind: str, r: Array, k: float | None = None) -> tuple[Array, Array]:
    """Loss ``rho(r)`` and weight ``w(r)`` of gtsam's m-estimators at whitened error norms ``r``.

    Huber: ``rho = r^2/2`` for ``r <= k``, else ``k (r - k/2)``; ``w = min(1, k/r)``.
    Cauchy: ``rho = k^2/2 log(1 + r^2/k^2)``; ``w = k^2 / (k^2 + r^2)``.
    """
    c = ROBUST_K[kind] if k is None else k
    r = np.abs(np.asarray(r, dtype=float))
    if kind == "huber":
        inside = r <= c
        return np.where(inside, 0.5 * r * r, c * (r - 0.5 * c)), np.where(inside, 1.0, c / np.where(inside, 1.0, r))
    if kind == "cauchy":
        return 0.5 * c * c * np.log1p(r * r / (c * c)), c * c / (c * c + r * r)
    raise ValueError(f"robust must be huber or cauchy, not {kind!r}")


@dataclass
class MeasurementRows:
    """Every measurement factor of a recording as rows of flat arrays, in the factor order of
    :meth:`~iscr_fusion.estimation.smoother.Smoother.build_graph` (state, message, model group).

    Per row: ``state``, ``model`` (index into the suite's models), ``sensor`` (index in its
    model), reading ``z`` and ``sigma``, and its ``factor``.  Per factor: ``factor_dof``.
    ``state_start[k]:state_start[k + 1]`` are the rows of state ``k``.
    """

    state: I32
    model: I32
    sensor: I32
    z: Array
    sigma: Array
    factor: I32
    factor_dof: IntArray
    state_start: IntArray

    @classmethod
    def build(cls, suite: SensorSuite, attached: Sequence[Sequence[dict[str, float]]]) -> MeasurementRows:
        """The rows of the readings attached to every state (``suite.split`` groups each message)."""
        order = {id(m): i for i, m in enumerate(suite.models)}
        f_state: list[int] = []
        f_model: list[int] = []
        sensor: list[IntArray] = []
        z: list[Array] = []
        start = [0]
        for k, readings in enumerate(attached):
            for r in readings:
                for m, names, zz in suite.split(r).groups:
                    f_state.append(k)
                    f_model.append(order[id(m)])
                    sensor.append(m.indices(names))
                    z.append(zz)
            start.append(len(f_state))
        dof = np.array([len(s) for s in sensor], dtype=np.int64)
        sensors = np.concatenate(sensor).astype(np.int32) if sensor else np.zeros(0, dtype=np.int32)
        model = np.repeat(np.array(f_model, dtype=np.int32), dof)
        sigma = np.empty(len(sensors))
        for i, m in enumerate(suite.models):
            sel = model == i
            sigma[sel] = m.sigma[sensors[sel]]
        fs = np.array(start, dtype=np.int64)  # factors of each state -> rows of each state
        row_start = np.concatenate([[0], np.cumsum(dof)])[fs]
        return cls(np.repeat(np.array(f_state, dtype=np.int32), dof), model, sensors,
                   np.concatenate(z) if z else np.zeros(0), sigma,
                   np.repeat(np.arange(len(dof), dtype=np.int32), dof), dof, row_start.astype(np.int64))

    def __len__(self) -> int:
        return len(self.z)


@dataclass
class Linearization:
    """The whitened system at a point: every state's measurement rows compressed to ``R`` (T, r, n),
    ``d`` (T, r) (the triangular factor of a QR of its robust-weighted rows ``[A | b]``: the same
    normal equations in at most ``n`` rows), the prior's ``b0`` and the process links' ``b_proc``
    (T-1, n) (their ``A`` blocks are constant: :class:`BatchProblem`), the cost, and the
    unweighted whitened error of every measurement row; ``b_cond`` (T, m) the conditioning
    prior's right-hand sides ``-A_c x_k`` when there is one."""

    R: Array
    d: Array
    b0: Array
    b_proc: Array
    cost: float
    whitened: Array
    b_cond: Array | None = None


class BatchProblem:
    """The smoothing problem over states ``X`` (T, n), as
    :func:`~iscr_fusion.estimation.optimizer.levenberg_marquardt` takes it."""

    def __init__(self, layout: StateLayout, suite: SensorSuite, rows: MeasurementRows, times: Sequence[int],
                 robust: str | None = None, conditioning: tuple[Array, Array] | None = None) -> None:
        self.layout = layout
        self.suite = suite
        self.rows = rows
        self.robust = robust
        self.T = len(times)
        n = layout.size
        self.n = n
        mu0, P0 = layout.prior()
        self.mu0 = mu0
        self.W0 = sqrt_information(P0)
        dt_ns = np.diff(np.asarray(times, dtype=np.int64))
        uniq, inv = np.unique(dt_ns, return_inverse=True)
        F = np.empty((len(uniq), n, n))
        W = np.empty((len(uniq), n, n))
        for i, d in enumerate(uniq):  # one (F, R) per distinct time step
            F[i], Q = layout.process(max(float(d) * 1e-9, MIN_DT))
            W[i] = sqrt_information(Q)
        self._F, self._W, self._link = F, W, inv.astype(np.int64).ravel()
        self._A_prev = -(W @ F)  # per distinct time step: A_prev = -R F, A_next = R
        self._identity_F = bool(np.all(F == np.eye(n)))
        self._by_model = []
        for i in range(len(suite.models)):
            sel = np.flatnonzero(rows.model == i)
            states, where = np.unique(rows.state[sel], return_inverse=True)
            self._by_model.append((sel, states, where.ravel()))
        self._unit: dict[int, Any] = {}
        # the conditioning prior (weak.conditioning_directions): A_c = diag(1/sigma) V^T at every state
        self._A_cond = None if conditioning is None else \
            np.ascontiguousarray((np.asarray(conditioning[0], dtype=float) / np.asarray(conditioning[1])).T)

    # ------------------------------------------------------------------ linearisation
    def residuals(self, X: Array) -> tuple[Array, Array]:
        """Unwhitened measurement errors ``e = h(x) - z`` (R,) and Jacobian rows ``H`` (R, n) at ``X``,
        each model evaluated for its states in batched calls of :data:`LINEARIZE_CHUNK` states."""
        rows = self.rows
        e = np.empty(len(rows))
        H = np.empty((len(rows), self.n))
        for model, (sel, states, where) in zip(self.suite.models, self._by_model):
            if not len(sel):
                continue
            for c0 in range(0, len(states), LINEARIZE_CHUNK):
                h, Hm = model.evaluate_all(X[states[c0:c0 + LINEARIZE_CHUNK]])
                part = (where >= c0) & (where < c0 + LINEARIZE_CHUNK)
                r = sel[part]
                s_loc = where[part] - c0
                e[r] = h[s_loc, rows.sensor[r]] - rows.z[r]
                H[r] = Hm[s_loc, rows.sensor[r]]
        return e, H

    def linearize(self, X: Array) -> tuple[Linearization, float]:
        """The whitened (robust-weighted) system at ``X``, compressed per state, and the cost there."""
        A, b, whitened, meas_cost = self.whitened_rows(X)
        R, d = self._compress(A, b)
        del A
        b0 = -self.W0 @ (X[0] - self.mu0)
        b_proc = self._process_rhs(X)
        cost = meas_cost + 0.5 * float(b0 @ b0) + 0.5 * float(np.sum(b_proc * b_proc))
        b_cond = None
        if self._A_cond is not None:
            b_cond = -(X @ self._A_cond.T)
            cost += 0.5 * float(np.sum(b_cond * b_cond))
        return Linearization(R, d, b0, b_proc, cost, whitened, b_cond), cost

    def whitened_rows(self, X: Array) -> tuple[Array, Array, Array, float]:
        """Every measurement factor's whitened rows at ``X`` as gtsam forms them: ``A`` (R, n) and
        ``b`` (R,) (robust-weighted), the unweighted whitened error, and the measurements' cost."""
        rows = self.rows
        e, H = self.residuals(X)
        inv_sigma = 1.0 / rows.sigma
        b = -e * inv_sigma
        A = H
        A *= inv_sigma[:, None]
        whitened = b.copy()
        if self.robust is not None:
            norms = np.sqrt(np.bincount(rows.factor, weights=b * b, minlength=len(rows.factor_dof)))
            loss, w = robust_loss(self.robust, norms)
            sw = np.sqrt(w)[rows.factor]
            A *= sw[:, None]
            b = b * sw
            meas_cost = float(loss.sum())
        else:
            meas_cost = 0.5 * float(b @ b)
        return A, b, whitened, meas_cost

    def _compress(self, A: Array, b: Array) -> tuple[Array, Array]:
        """Per state, the upper-triangular ``[R | d]`` of a QR of its rows ``[A | b]`` (batched over a
        chunk of states, rows zero-padded): ``R^T R = A^T A`` and ``R^T d = A^T b``."""
        st = self.rows.state_start
        counts = np.diff(st)
        n = self.n
        r = int(min(counts.max(initial=0), n))
        R = np.zeros((self.T, r, n))
        d = np.zeros((self.T, r))
        for c0 in range(0, self.T, LINEARIZE_CHUNK):
            c1 = min(c0 + LINEARIZE_CHUNK, self.T)
            m = int(counts[c0:c1].max(initial=0))
            if m == 0:
                continue
            r0, r1 = int(st[c0]), int(st[c1])
            local = self.rows.state[r0:r1] - c0
            pos = np.arange(r0, r1) - st[self.rows.state[r0:r1]]
            aug = np.zeros((c1 - c0, m, n + 1))
            aug[local, pos, :n] = A[r0:r1]
            aug[local, pos, n] = b[r0:r1]
            q: Array = np.asarray(np.linalg.qr(aug, mode="r"))
            k = min(m, n)
            R[c0:c1, :k] = q[:, :k, :n]
            d[c0:c1, :k] = q[:, :k, n]
        return R, d

    def _process_rhs(self, X: Array) -> Array:
        """``b = -R (x_k - F x_{k-1})`` of every link, (T-1, n), one product per distinct time step."""
        r = X[1:] - X[:-1] if self._identity_F else np.empty((max(self.T - 1, 0), self.n))
        b = np.empty_like(r)
        link = self._link
        groups = range(len(self._W)) if len(self._W) <= 64 else None
        if groups is None:  # every step distinct (a jittery clock): gather in chunks
            for c0 in range(0, len(link), LINEARIZE_CHUNK):
                sl = slice(c0, c0 + LINEARIZE_CHUNK)
                if not self._identity_F:
                    r[sl] = X[1:][sl] - np.einsum("kij,kj->ki", self._F[link[sl]], X[:-1][sl])
                b[sl] = -np.einsum("kij,kj->ki", self._W[link[sl]], r[sl])
            return b
        for u in groups:
            idx = np.flatnonzero(link == u)
            if not self._identity_F:
                r[idx] = X[1:][idx] - X[:-1][idx] @ self._F[u].T
            b[idx] = -(r[idx] @ self._W[u].T)
        return b

    def _unit_noise(self, m: int) -> Any:
        u = self._unit.get(m)
        if u is None:
            u = self._unit[m] = gtsam.noiseModel.Unit.Create(m)
        return u

    def gaussian_graph(self, lin: Linearization, lam: float = 0.0) -> gtsam.GaussianFactorGraph:
        """The linear system as gtsam factors: per state its measurement rows (and the prior on
        ``x_0``), per link the process rows, and ``sqrt(lam) I`` per state when damped."""
        g = gtsam.GaussianFactorGraph()
        st = self.rows.state_start
        n = self.n
        r = lin.R.shape[1]
        for k in range(self.T):
            has_rows = st[k + 1] > st[k]
            a, b = lin.R[k], lin.d[k]
            if k == 0:
                a, b = (np.vstack([self.W0, a]), np.concatenate([lin.b0, b])) if has_rows else (self.W0, lin.b0)
            elif not has_rows:
                continue
            g.push_back(gtsam.JacobianFactor(X(k), a, b, self._unit_noise(len(b) if k == 0 else r)))
        if self._A_cond is not None and lin.b_cond is not None:
            cu = self._unit_noise(len(self._A_cond))
            for k in range(self.T):
                g.push_back(gtsam.JacobianFactor(X(k), self._A_cond, lin.b_cond[k], cu))
        unit = self._unit_noise(n)
        link, W, AP = self._link, self._W, self._A_prev
        for k in range(1, self.T):
            u = link[k - 1]
            g.push_back(gtsam.JacobianFactor(X(k - 1), AP[u], X(k), W[u], lin.b_proc[k - 1], unit))
        if lam > 0:
            s = np.sqrt(lam) * np.eye(n)
            zero = np.zeros(n)
            for k in range(self.T):
                g.push_back(gtsam.JacobianFactor(X(k), s, zero, unit))
        return g

    # ------------------------------------------------------------------ the optimiser's interface
    def solve(self, lin: Linearization, lam: float) -> Array:
        """The Gauss–Newton (``lam = 0``) or damped step (T, n), solved by gtsam."""
        gfg = self.gaussian_graph(lin, lam)
        try:
            delta = gfg.optimize()
        except RuntimeError:  # Cholesky finds it indeterminate: QR, which does not square the condition
            delta = gfg.optimize(gtsam.EliminateQR)
        out: Array = np.asarray(delta.vector(), dtype=float).reshape(self.T, self.n)
        return out

    @staticmethod
    def retract(X: Array, delta: Array) -> Array:
        """``X + delta`` (vector states)."""
        return X + delta

    @staticmethod
    def step_size(delta: Array) -> float:
        """The largest entry of a step."""
        return float(np.max(np.abs(delta))) if delta.size else 0.0

    # ------------------------------------------------------------------ results
    def marginals(self, lin: Linearization) -> list[Array]:
        """Marginal covariance of every state (symmetrised), from the Bayes tree gtsam eliminates
        the system into (as ``gtsam.Marginals`` does, without keeping a copy of the graph)."""
        tree = self.gaussian_graph(lin).eliminateMultifrontal()
        out = []
        for k in range(self.T):
            P = tree.marginalCovariance(X(k))
            out.append(0.5 * (P + P.T))
        return out

    def whitened_residuals(self, lin: Linearization) -> list[tuple[float, int]]:
        """Per measurement factor: (sum of squared whitened residuals, dof), without the robust weight."""
        w = lin.whitened
        chi = np.bincount(self.rows.factor, weights=w * w, minlength=len(self.rows.factor_dof))
        return list(zip(chi.tolist(), self.rows.factor_dof.tolist()))

    @property
    def n_factors(self) -> int:
        """Factors of the equivalent gtsam graph: the prior, the process links, the measurement factors."""
        return 1 + max(self.T - 1, 0) + len(self.rows.factor_dof) + (self.T if self._A_cond is not None else 0)
