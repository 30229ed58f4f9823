"""The EKF's innovation (prediction-error) log-likelihood of a recording, as a function of noise scales.

For noise parameters ``theta`` the EKF's innovations ``y_k = z_k - h(x_k^-)`` with covariances
``S_k = H_k P_k^- H_k^T + R_k`` give the prediction-error decomposition

``log p(z_1..z_K | theta) = -1/2 sum_k (y_k^T S_k^-1 y_k + log det S_k + m_k log 2 pi)``.

The noise enters through scales: the process covariance is ``D Q(dt) D`` with ``D = diag(d)``
(``d`` one scale per estimation state; ``Q`` the layout's process covariance, so a scale ``a`` on
a ``process_sigma`` multiplies that state's entries, and its rate's with constant velocity), the
prior of the tendon biases (``10 bias_sigma``) takes their scale, and each reading's ``sigma``
is multiplied by its sensor group's scale (a group: one segment's strings, one segment's tendons,
the encoders).

Two evaluations:

* :func:`ekf_pass` runs the EKF itself (the tracker's prediction and Joseph-form update, message
  by message, no gate: :func:`~iscr_fusion.estimation.kalman.predict`,
  :func:`~iscr_fusion.estimation.kalman.joseph_update`) and records, at every update, the prior
  mean, ``h`` and ``H``: its likelihood is the exact one, and it gives the NIS of every sensor group.
* :class:`Linearization` keeps those records: with ``h(x) ~ h(x_ref) + H (x - x_ref)`` the
  filter becomes a linear Kalman filter whose matrices do not depend on ``theta``;
  :meth:`Linearization.loglik` runs it for a whole batch of parameter vectors at once (one
  numpy call per operation for all of them, messages with one stamp merged into one update,
  which is exact for a linear model; :func:`~iscr_fusion.estimation.kalman.simple_update`, and
  :func:`~iscr_fusion.estimation.kalman.rts_step` for its smoother).  At the recording's own
  ``theta`` it equals the exact likelihood; elsewhere it differs by the second-order change of
  ``h`` between the two filters' means (re-linearising at the optimum closes the gap,
  :mod:`iscr_fusion.estimation.tune`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from .._typing import Array, IntArray
from .kalman import joseph_update, predict, rts_step, simple_update
from .models import Model, SensorSuite, StateLayout
from .propagate import symmetrize
from .types import Measurement

LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class Step:
    """One message of the recording, cleaned: its time and readings grouped by model.

    ``groups`` holds ``(model, names, z, group)`` with ``group`` the sensor-group index.
    """

    t_ns: int
    groups: list[tuple[Model, list[str], Array, int]]


@dataclass
class Problem:
    """A recording prepared for likelihood evaluations.

    ``steps`` are the messages in order (readings rejected by the EKF's gate removed),
    ``group_names`` name the sensor groups (one per model of the suite: ``seg1 strings``,
    ``seg1 tendons``, ``encoders``), ``counts`` the readings of each group.
    """

    layout: StateLayout
    suite: SensorSuite
    steps: list[Step]
    group_names: list[str]
    counts: IntArray
    rejected: int = 0
    refused: int = 0

    @classmethod
    def build(cls, layout: StateLayout, measurements: Sequence[Measurement],
              rejected: Sequence[set[str]] | None = None) -> Problem:
        """Group the readings of every message (``rejected[i]``: names to leave out of message ``i``;
        a message older than the one before is left out, as the tracker refuses it)."""
        suite = SensorSuite(layout)
        gid = {id(m): i for i, m in enumerate(suite.models)}
        names = [group_name(m) for m in suite.models]
        counts = np.zeros(len(names), dtype=np.int64)
        steps: list[Step] = []
        n_rej = refused = 0
        last: int | None = None
        for i, m in enumerate(measurements):
            if last is not None and m.t_ns < last:
                refused += 1
                continue
            last = m.t_ns
            drop = rejected[i] if rejected is not None else set()
            readings = {k: v for k, v in m.readings.items() if k not in drop} if drop else m.readings
            n_rej += len(m.readings) - len(readings)
            groups = []
            for model, nm, z in suite.split(readings).groups:
                g = gid[id(model)]
                counts[g] += len(nm)
                groups.append((model, nm, z, g))
            steps.append(Step(m.t_ns, groups))
        return cls(layout, suite, steps, names, counts, n_rej, refused)


def group_name(model: Model) -> str:
    """``<segment> strings``, ``<segment> tendons`` or ``encoders``."""
    seg = getattr(model, "segment", None)
    return model.kind if seg is None else f"{seg.name} {model.kind}"


@dataclass
class PassResult:
    """What one EKF pass gives: the log-likelihood, per group the NIS sum and its dof, and the
    linearisation records (when asked for)."""

    loglik: float
    nis: Array
    dof: IntArray
    updates: int
    records: list[tuple[int, Array, Array, Array, Array, IntArray]] = field(default_factory=list)
    means: list[Array] = field(default_factory=list)

    def nis_per_dof(self) -> Array:
        """Mean NIS per degree of freedom of every group (NaN where a group had no readings)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            out: Array = np.where(self.dof > 0, self.nis / np.maximum(self.dof, 1), np.nan)
        return out


def prior(layout: StateLayout, d: Array) -> tuple[Array, Array]:
    """The prior mean and covariance with state scales ``d``: only the bias priors
    (``10 bias_sigma``) take their scale; the prior of ``q`` and ``qdot`` is the description's."""
    x0, P0 = layout.prior()
    if layout.bias_index:
        b = np.array(list(layout.bias_index.values()))
        s = np.ones(layout.size)
        s[b] = d[b]
        P0 = P0 * np.outer(s, s)
    return x0, P0


def ekf_pass(problem: Problem, d: Array, r: Array, record: bool = False) -> PassResult:
    """The EKF over the problem's messages with state scales ``d`` (n,) and group scales ``r`` (G,).

    Per message: predict to its stamp (``x = F x``, ``P = F P F^T + D Q D``; nothing when the stamp
    is the previous one), evaluate every group's model at the prior mean, update all of them
    together (Joseph form, symmetrised).  ``record`` keeps ``(t_ns, x^-, z - h(x^-) + H x^-, H,
    sigma, group per row)`` of every update for :class:`Linearization`.
    """
    layout = problem.layout
    x, P = prior(layout, d)
    DD = np.outer(d, d)
    cache: dict[int, tuple[Array, Array]] = {}
    t_prev: int | None = None
    ll = 0.0
    G = len(problem.group_names)
    nis = np.zeros(G)
    dof = np.zeros(G, dtype=np.int64)
    out = PassResult(0.0, nis, dof, 0)
    for st in problem.steps:
        if t_prev is not None and st.t_ns > t_prev:
            key = st.t_ns - t_prev
            FQ = cache.get(key)
            if FQ is None:
                F, Q = layout.process(key * 1e-9)
                FQ = cache[key] = (F, Q * DD)
            x, P = predict(x, P, *FQ)
        t_prev = st.t_ns
        if not st.groups:
            if record:
                out.means.append(x.copy())
            continue
        evs = [model.evaluate(x, names) for model, names, _, _ in st.groups]
        z = np.concatenate([g[2] for g in st.groups])
        h = np.concatenate([e.h for e in evs])
        H = np.vstack([e.H for e in evs])
        gids = np.concatenate([np.full(len(g[1]), g[3]) for g in st.groups])
        sig = np.concatenate([e.sigma for e in evs])
        rv = (sig * r[gids]) ** 2
        y = z - h
        S = H @ P @ H.T
        S.flat[:: len(rv) + 1] += rv
        S = symmetrize(S)
        start = 0
        for (_, names, _, g) in st.groups:
            k = slice(start, start + len(names))
            nis[g] += float(y[k] @ np.linalg.solve(S[k, k], y[k]))
            dof[g] += len(names)
            start = k.stop
        if record:
            out.records.append((st.t_ns, x.copy(), y + H @ x, H, sig, gids))
        upd = joseph_update(x, P, H, rv, y, S)
        ll -= 0.5 * (upd.nis + upd.log_det_s + len(y) * LOG_2PI)
        x, P = upd.x, upd.P
        out.updates += 1
        if record:
            out.means.append(x.copy())
    out.loglik = ll
    return out


@dataclass
class _Merged:
    t_ns: int
    dt_key: int
    z: Array
    H: Array
    sigma: Array
    gids: IntArray


@dataclass
class Statistics:
    """The linearised filter's log-likelihood and, from the RTS smoother, the expected
    normalised squares that give its gradient (Fisher's identity) and the EM update.

    ``process`` (n, n): ``sum_k (D Q_k D)^-1 * E[w_k w_k^T | z]`` (elementwise) over the process
    steps, ``w_k = x_k - F_k x_{k-1}``; ``steps`` the number of process steps; ``sensor`` (G,):
    ``sum E[e_i^2 | z] / (sigma_i r_g)^2`` over the readings of each group, ``e = z - H x``;
    ``count`` (G,) the readings; ``prior`` (n,): ``E[x_i^2 | z] / P0_ii`` at the first update.
    For a scale ``exp(u)`` on a set ``S`` of states, ``d loglik / du = sum_{i,j in S} process_ij
    - |S| steps`` (plus ``sum_S prior - |S|`` for a bias); for a group scale, ``sensor_g - count_g``.
    """

    loglik: float
    process: Array
    steps: int
    sensor: Array
    count: Array
    prior: Array


class Linearization:
    """The EKF linearised along the prior means of one :func:`ekf_pass` (see the module docstring).

    Updates that share a stamp are merged into one (exact for a linear model).
    """

    def __init__(self, problem: Problem, result: PassResult | None, steps: list[_Merged] | None = None) -> None:
        self.layout = problem.layout
        self.problem = problem
        self.n_groups = len(problem.group_names)
        if steps is None:
            steps = []
            t_prev: int | None = None
            for t, _, zl, H, sig, gids in result.records if result is not None else []:
                if steps and t == t_prev:
                    m = steps[-1]
                    m.z = np.concatenate([m.z, zl])
                    m.H = np.vstack([m.H, H])
                    m.sigma = np.concatenate([m.sigma, sig])
                    m.gids = np.concatenate([m.gids, gids])
                else:
                    steps.append(_Merged(t, 0 if t_prev is None else t - t_prev, zl, H, sig, gids))
                t_prev = t
        self.steps = steps
        self._process: dict[int, tuple[Array, Array, Array]] = {}
        for m in steps:
            if m.dt_key > 0 and m.dt_key not in self._process:
                F, Q = self.layout.process(m.dt_key * 1e-9)
                Qi = np.asarray(np.linalg.inv(Q), dtype=np.float64)
                self._process[m.dt_key] = (F, Q, Qi)
        self.random_walk = self.layout.motion == "random_walk" and self.layout.robot.shape_prior is None
        self.general = self.layout.robot.shape_prior is not None  # F of a mechanics prior: F X F^T in full
        self.readings = int(sum(len(m.z) for m in steps))
        self._gids = np.concatenate([m.gids for m in steps]) if steps else np.zeros(0, dtype=np.int64)

    def _transition(self, X: Array, dt: float, F: Array | None = None) -> Array:
        """``F X F^T`` for the constant-velocity ``F = I + dt E`` (``E`` moves each rate onto its
        state, :meth:`StateLayout.process`), for one covariance or a stack (..., n, n): two row and
        column updates, ``O(n^2)`` instead of two ``O(n^3)`` products."""
        if self.general and F is not None:
            out: Array = F @ X @ F.T
            return out
        n, r = self.layout.n_q, self.layout.rate_slice
        Y = X.copy()
        Y[..., :n, :] += dt * X[..., r, :]
        Y[..., :, :n] += dt * Y[..., :, r]
        return Y

    def windows(self, count: int, length: int) -> Linearization:
        """The same linear model observed only in ``count`` evenly spaced runs of ``length``
        consecutive updates (the process noise over each gap is exact): the likelihood of a subset
        of the readings that keeps the recording's time steps, for a cheap start of the optimiser."""
        K = len(self.steps)
        if count * length >= K:
            return self
        starts = np.linspace(0, K - length, count).astype(int)
        idx = sorted({int(i) for a in starts for i in range(a, a + length)})
        kept = [self.steps[i] for i in idx]
        steps = [_Merged(m.t_ns, 0 if i == 0 else m.t_ns - kept[i - 1].t_ns, m.z, m.H, m.sigma, m.gids)
                 for i, m in enumerate(kept)]
        return Linearization(self.problem, None, steps)

    def loglik(self, d: Array, r: Array) -> float:
        """The linearised innovation log-likelihood for state scales ``d`` (n,) and group scales ``r`` (G,)."""
        return self._forward(d, r, keep=False)[0]

    def _forward(self, d: Array, r: Array, keep: bool
                 ) -> tuple[float, list[tuple[Array, Array, Array, Array]]]:
        n = self.layout.size
        x, P = prior(self.layout, d)
        DD = np.outer(d, d)
        d2 = d**2
        grow: dict[int, Array] = {}
        ll = 0.0
        kept: list[tuple[Array, Array, Array, Array]] = []
        for st in self.steps:
            if st.dt_key:
                F, Q, _ = self._process[st.dt_key]
                if self.random_walk:
                    q = grow.get(st.dt_key)
                    if q is None:
                        q = grow[st.dt_key] = np.diagonal(Q) * d2
                    P = P.copy()
                    P.flat[:: n + 1] += q
                else:
                    x = F @ x
                    P = self._transition(P, st.dt_key * 1e-9, F) + Q * DD
            xp, Pp = x, P
            upd = simple_update(x, P, st.H, (st.sigma * r[st.gids]) ** 2, st.z - st.H @ x)
            ll -= 0.5 * (upd.nis + upd.log_det_s + len(st.z) * LOG_2PI)
            x, P = upd.x, upd.P
            if keep:
                kept.append((xp, Pp, x, P))
        return ll, kept

    def statistics(self, d: Array, r: Array) -> Statistics:
        """Forward filter and RTS smoother at scales ``d``, ``r``: the :class:`Statistics`."""
        ll, kept = self._forward(d, r, keep=True)
        n = self.layout.size
        K = len(self.steps)
        A = np.zeros(n) if self.random_walk else np.zeros((n, n))
        normalised: list[Array] = []
        xs, Ps = kept[-1][2], kept[-1][3]
        for k in range(K - 1, -1, -1):
            st = self.steps[k]
            e = st.z - st.H @ xs
            normalised.append((e**2 + ((st.H @ Ps) * st.H).sum(axis=1)) / (st.sigma * r[st.gids]) ** 2)
            if k == 0:
                break
            xf, Pf = kept[k - 1][2], kept[k - 1][3]  # filtered at k - 1
            xp, Pp = kept[k][0], kept[k][1]          # predicted at k
            F, _, Qi = self._process[st.dt_key]
            xs_prev, Ps_prev, Gt = rts_step(Pf, Pp, Pf if self.random_walk else F @ Pf, Ps, xf, xp, xs)
            assert xs_prev is not None
            G = Gt.T
            if self.random_walk:  # Q diagonal: only the diagonal of E[w w^T] is needed
                delta = xs - xs_prev
                A += np.diagonal(Qi) * (delta**2 + np.diagonal(Ps) + np.diagonal(Ps_prev) - 2.0 * (Ps * G).sum(axis=1))
            else:
                C = Ps @ Gt                          # Cov(x_k, x_{k-1} | z)
                delta = xs - F @ xs_prev
                FC = F @ C.T
                A += Qi * (np.outer(delta, delta) + Ps + F @ Ps_prev @ F.T - FC - FC.T)
            xs, Ps = xs_prev, Ps_prev
        _, P0 = prior(self.layout, d)
        pr = (xs**2 + np.diagonal(Ps)) / np.diagonal(P0)
        sensor = np.bincount(self._gids, weights=np.concatenate(normalised[::-1]),
                             minlength=self.n_groups).astype(np.float64)
        count: Array = np.bincount(self._gids, minlength=self.n_groups).astype(np.float64)
        Am = np.diag(A) if self.random_walk else A
        return Statistics(ll, Am / np.outer(d, d), K - 1 if K else 0, sensor, count, pr)

    def score(self, d: Array, r: Array, state_masks: Array, group_masks: Array) -> tuple[float, Array, Array]:
        """Log-likelihood, its gradient and its Fisher information in log-scales ``u``.

        Parameter ``p`` scales the states of ``state_masks[p]`` (n,) and the sensor groups of
        ``group_masks[p]`` (G,) by ``exp(u_p)``.  The derivatives of the filter's mean and covariance
        are carried along it (for the optimal gain, ``dP+ = A dP- A^T + K dR K^T`` with
        ``A = I - K H``); per update, with ``S`` the innovation covariance,

        ``dl_k/du_p = -(dy_p^T S^-1 y) + 1/2 y^T S^-1 dS_p S^-1 y - 1/2 tr(S^-1 dS_p)`` and the
        Fisher information ``I_pq = sum_k 1/2 tr(S^-1 dS_p S^-1 dS_q) + dy_p^T S^-1 dy_q``
        (the expected negative Hessian; Fisher scoring steps by ``I^-1 g``).
        """
        n = self.layout.size
        p = len(state_masks)
        Dm = state_masks * d[None, :]                     # dd/du (p, n)
        x, P = prior(self.layout, d)
        dx = np.zeros((p, n))
        dP = np.zeros((p, n, n))
        if self.layout.bias_index:
            b = np.array(list(self.layout.bias_index.values()))
            dP[:, b, b] = 2.0 * P[b, b][None, :] * state_masks[:, b]
        DD = np.outer(d, d)
        dDD = DD[None] * (state_masks[:, :, None] + state_masks[:, None, :])
        grow: dict[int, tuple[Array, Array]] = {}
        ll = 0.0
        g = np.zeros(p)
        info = np.zeros((p, p))
        eye_n = np.eye(n)
        for st in self.steps:
            if st.dt_key:
                F, Q, _ = self._process[st.dt_key]
                pre = grow.get(st.dt_key)
                if self.random_walk:
                    if pre is None:
                        q = np.diagonal(Q)
                        pre = grow[st.dt_key] = (q * d**2, 2.0 * q[None, :] * d[None, :] * Dm)
                    P = P.copy()
                    P.flat[:: n + 1] += pre[0]
                    dP = dP.copy()
                    dP[:, np.arange(n), np.arange(n)] += pre[1]
                else:
                    if pre is None:
                        pre = grow[st.dt_key] = (Q * DD, Q[None] * dDD)
                    dt = st.dt_key * 1e-9
                    x = F @ x
                    P = self._transition(P, dt, F) + pre[0]
                    dx = dx @ F.T
                    dP = self._transition(dP, dt, F) + pre[1]
            H = st.H
            m = len(st.z)
            rv = (st.sigma * r[st.gids]) ** 2
            drv = 2.0 * rv[None, :] * group_masks[:, st.gids]  # dR/du (p, m), diagonal
            HP = H @ P
            S = HP @ H.T
            S.flat[:: m + 1] += rv
            c, Sinv, info_ = lapack.dposv(S, np.eye(m), lower=1)
            if info_:
                raise np.linalg.LinAlgError("innovation covariance not positive definite")
            y = st.z - H @ x
            Sy = Sinv @ y
            ll -= 0.5 * (float(y @ Sy) + 2.0 * float(np.log(c.diagonal()).sum()) + m * LOG_2PI)
            dS = ((H @ dP).reshape(p * m, n) @ H.T).reshape(p, m, m)
            dS[:, np.arange(m), np.arange(m)] += drv
            dy = -(dx @ H.T)                               # (p, m)
            dSSy = dS @ Sy                                 # (p, m)
            g += -(dy @ Sy) + 0.5 * (dSSy @ Sy) - 0.5 * (dS.reshape(p, m * m) @ Sinv.ravel())  # tr(S^-1 dS_p)
            M = Sinv @ dS                                  # (p, m, m)
            Mt = M.transpose(0, 2, 1).reshape(p, m * m)
            info += 0.5 * (M.reshape(p, m * m) @ Mt.T) + dy @ Sinv @ dy.T  # tr(M_p M_q) as one product
            K = HP.T @ Sinv                                # (n, m)
            A = eye_n - K @ H
            dKy = dP @ (H.T @ Sy) - dSSy @ K.T             # (p, n)
            x = x + K @ y
            P = A @ P
            P = 0.5 * (P + P.T)
            dx = dx @ A.T + dKy
            # A dP_p A^T + K dR_p K^T; the right products as one matrix product over the stack
            dP = ((A @ dP).reshape(p * n, n) @ A.T + (K[None] * drv[:, None, :]).reshape(p * n, m) @ K.T
                  ).reshape(p, n, n)
        return ll, g, 0.5 * (info + info.T)
