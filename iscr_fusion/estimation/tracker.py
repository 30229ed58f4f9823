"""Online EKF tracking (filterpy): the streaming API behind ``iscr-fusion track``.

Each call of :meth:`Tracker.update` predicts the state to the message time with the process
model (random walk or constant velocity, :class:`~iscr_fusion.models.StateLayout`), then updates
it with the readings the message carries (asynchronous sensors).  The filter is filterpy's
``ExtendedKalmanFilter``: ``tracker.ekf.x`` and ``tracker.ekf.P`` are the state and its
covariance, its ``predict`` propagates them; the update is filterpy's Joseph-form arithmetic
written out here (:func:`joseph_update`: one solve gives the gain and the NIS, where filterpy
inverts ``S`` with scipy and builds its callbacks; measured to be the largest cost of an update),
and it leaves ``ekf.x``, ``ekf.P``, ``ekf.y``, ``ekf.S``, ``ekf.x_post``, ``ekf.P_post`` as
filterpy's update does.  All readings of a message are evaluated in one stacked call
(:meth:`~iscr_fusion.estimation.models.SensorSuite.stacked`), and ``S = H P H^T + R`` once: the
gate takes its diagonal blocks.

Faults:
* *Gating.* Per sensor group (a segment's strings, its tendons, the encoders), the normalised
  innovation squared ``y^T S^-1 y`` is compared with the chi-square quantile ``gate`` for the
  group's size; while it fails, the reading with the largest ``|y_i| / sqrt(S_ii)`` is rejected.
* NaN/inf readings and readings beyond their geometric bound are skipped and counted; unknown
  names are ignored and counted (both by :meth:`~iscr_fusion.estimation.models.SensorSuite.split`).
* Numerical health (:mod:`~iscr_fusion.estimation.health`, after every :meth:`Tracker.fuse`): a
  covariance that is not symmetric positive definite is repaired and counted; a filter whose
  NIS stays above its 99.9% bound is reported and re-initialised from the static solve.
* A message older than the previous one is refused with a warning (the estimate is unchanged).
* During a dropout only the prediction runs, so the covariance grows with ``Q`` until readings return.

The iterated update (``iterations > 1``) relinearises the measurement model at the current
iterate (an IEKF): ``x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i))``.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from .._typing import Array, IntArray
from ..conventions import DEFAULT_GATE, POINTS_PER_SEGMENT
from ..kinematics.robot import Robot
from .adaptive import AdaptiveProcessNoise
from .health import HealthMonitor
from .models import Evaluation, SensorSuite, StackedSensors, StateLayout
from .propagate import (
    StrainColumns,
    backbone_with_covariance,
    propagate_state,
    strain_columns,
    strain_part,
    stretched_frames,
    stretched_tip_with_covariance,
    symmetrize,
    tip_with_covariance,
)
from .types import Measurement

IEKF_STEP_TOL = 1e-10
"""The iterated update stops when no state moves more than this [state units]."""
PROCESS_CACHE_SIZE = 256
"""Distinct time steps whose ``(F, Q)`` the tracker keeps."""


@dataclass
class TrackEstimate:
    """The tracker's estimate after one message.

    Attributes
    ----------
    t_ns : time [ns].  mean, cov : estimation state (``layout.names``) and covariance.
    nis : normalised innovation squared of the accepted readings (None without readings),
        ``nis_dof`` its degrees of freedom.  rejected : names rejected by the gate.
    skipped : NaN/inf readings skipped.  refused : the message was older than the last one.
    innovations : accepted name -> innovation [m or rad]; predicted : accepted name -> h(x^-).
    """

    t_ns: int
    mean: Array
    cov: Array
    robot: Robot
    n_q: int
    nis: float | None = None
    nis_dof: int = 0
    rejected: list[str] = field(default_factory=list)
    skipped: int = 0
    refused: bool = False
    innovations: dict[str, float] = field(default_factory=dict)
    predicted: dict[str, float] = field(default_factory=dict)
    strain: StrainColumns = ()
    """The axial strains in the state (:data:`~iscr_fusion.estimation.propagate.StrainColumns`)."""
    _tip: tuple[Array, Array] | None = field(default=None, repr=False)

    @property
    def q(self) -> Array:
        """Robot state (joint angles, coefficients)."""
        return self.mean[: self.n_q]

    def _tip_pair(self) -> tuple[Array, Array]:
        if self._tip is None:
            n = self.n_q
            if not self.strain:
                self._tip = tip_with_covariance(self.robot, self.q, self.cov[:n, :n])
            else:  # the segments stretched by their strains (estimation.propagate)
                self._tip = stretched_tip_with_covariance(self.robot, self.mean, self.cov, n, self.strain)
        return self._tip

    @property
    def tip(self) -> Array:
        """Tip pose (4x4), base frame."""
        return self.robot.tip(self.q) if self._tip is None and not self.strain else self._tip_pair()[0]

    @property
    def tip_cov(self) -> Array:
        """6x6 tip covariance (``datasets/README.md`` section 4)."""
        return self._tip_pair()[1]

    def frames(self, points_per_segment: int = POINTS_PER_SEGMENT) -> Array:
        """Backbone frames (N, 4, 4), without their covariances (stretched by the strains)."""
        if not self.strain:
            return self.robot.backbone(self.q, points_per_segment)
        return stretched_frames(self.robot, self.q, self.mean[[i for _, i in self.strain]],
                                [j for j, _ in self.strain], points_per_segment)

    def backbone(self, points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
        """Backbone frames (N, 4, 4) and 3x3 position covariances (N, 3, 3)."""
        n = self.n_q
        if not self.strain:
            return backbone_with_covariance(self.robot, self.q, self.cov[:n, :n], points_per_segment)
        part = strain_part(self.mean, self.cov, n, self.strain)
        _, _, F, Fc = propagate_state(self.robot, self.q, self.cov[:n, :n], points_per_segment, "linear", part)
        return F, Fc


_NONE = np.zeros(0)
_NONE_S = np.zeros((0, 0))


class Tracker:
    """Causal EKF over the estimation state of :class:`~iscr_fusion.models.StateLayout`.

    Parameters
    ----------
    robot : the robot description.
    motion : ``random_walk`` or ``constant_velocity``.
    tendon_bias : estimate a bias per tendon that has ``bias_sigma``.
    gate : chi-square probability of the per-group gate (None: no gating).
    iterations : 1 for the EKF, more for the iterated EKF (large bends).
    adaptive : adapt the process noise to the recent innovations
        (:class:`~iscr_fusion.estimation.adaptive.AdaptiveProcessNoise`).
    """

    def __init__(self, robot: Robot, motion: str = "random_walk", tendon_bias: bool = False,
                 gate: float | None = DEFAULT_GATE, iterations: int = 1, adaptive: bool = False) -> None:
        self.robot = robot
        self.layout = StateLayout(robot, motion, tendon_bias)
        self.strain = strain_columns(robot, self.layout.names)
        self.suite = SensorSuite(self.layout)
        self.gate = gate
        self.iterations = max(1, int(iterations))
        n = self.layout.size
        self.ekf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
        x0, P0 = self.layout.prior()
        self.ekf.x = x0.copy()
        self.ekf.P = P0.copy()
        self.t_ns: int | None = None
        self.counts = {"updates": 0, "refused": 0, "skipped": 0, "rejected": 0, "unknown": 0, "readings": 0}
        self._thresholds: dict[int, float] = {}
        self._process: dict[int, tuple[Array, Array]] = {}
        self.adaptive = AdaptiveProcessNoise(self.layout) if adaptive else None
        self._blocks: dict[tuple[int, ...], tuple[IntArray, NDArray[np.bool_], Array]] = {}
        self.health = HealthMonitor(self)

    def reset(self, mean: Array | None = None, cov: Array | None = None) -> None:
        """Restart from the prior (or from ``mean``, ``cov``)."""
        x0, P0 = self.layout.prior()
        self.ekf.x = (x0 if mean is None else np.asarray(mean, dtype=float)).copy()
        self.ekf.P = (P0 if cov is None else np.asarray(cov, dtype=float)).copy()
        self.t_ns = None

    def _threshold(self, dof: int) -> float:
        th = self._thresholds.get(dof)
        if th is None:
            th = float(chi2.ppf(self.gate, dof)) if self.gate is not None else np.inf
            self._thresholds[dof] = th
        return th

    def _estimate(self, t_ns: int, nis: float | None = None, nis_dof: int = 0, rejected: list[str] | None = None,
                  skipped: int = 0, refused: bool = False, innovations: dict[str, float] | None = None,
                  predicted: dict[str, float] | None = None) -> TrackEstimate:
        return TrackEstimate(t_ns, np.array(self.ekf.x, dtype=float), np.array(self.ekf.P, dtype=float), self.robot,
                             self.layout.n_q, nis, nis_dof, rejected or [], skipped, refused, innovations or {},
                             predicted or {}, self.strain)

    def _gate(self, sizes: list[int], names: list[list[str]], S: Array, y: Array) -> tuple[NDArray[np.bool_] | None,
                                                                                          list[str]]:
        """Chi-square gate per group, every group in one batched solve per round.

        ``S = H P H^T + R`` of all the readings (its diagonal blocks are the groups'
        ``S_g = H_g P H_g^T + R_g``), ``y`` their innovations.  A failing group loses its reading
        with the largest ``|y_i| / sqrt(S_ii)`` and is tested again in the next round.  Returns the
        mask of the kept rows (None when all are kept) and the rejected names.
        """
        rejected: list[str] = []
        blocks = self._blocks.get(tuple(sizes))
        if blocks is None:
            rows, pad = gate_blocks(sizes)
            blocks = self._blocks[tuple(sizes)] = (rows, pad, np.array([self._threshold(c) for c in sizes]))
        rows, pad, thresholds = blocks
        Sb = np.where(pad, np.eye(rows.shape[1]), S[rows[:, :, None], rows[:, None, :]])
        Y = np.where(pad[:, 0], 0.0, y[rows])
        d2 = np.einsum("ai,ai->a", Y, np.linalg.solve(Sb, Y[..., None])[..., 0])
        if np.all(d2 <= thresholds):  # the usual case: every group passes the first round
            return None, rejected
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        keeps = [np.arange(a, b) for a, b in itertools.pairwise(starts)]
        changed = False
        while True:
            active = [g for g, k in enumerate(keeps) if len(k)]
            if not active:
                break
            m = max(len(keeps[g]) for g in active)
            Sb = np.empty((len(active), m, m))
            Y = np.zeros((len(active), m))
            for a, g in enumerate(active):
                k = keeps[g]
                c = len(k)
                if c == m:
                    Sb[a] = S[k[0]:k[0] + c, k[0]:k[0] + c] if k[-1] - k[0] == c - 1 else S[np.ix_(k, k)]
                else:
                    Sb[a] = np.eye(m)
                    Sb[a, :c, :c] = S[np.ix_(k, k)]
                Y[a, :c] = y[k]
            d2 = np.einsum("ai,ai->a", Y, np.linalg.solve(Sb, Y[..., None])[..., 0])
            failed = False
            for a, g in enumerate(active):
                k = keeps[g]
                if not d2[a] <= self._threshold(len(k)):  # NaN fails too
                    score = np.abs(y[k]) / np.sqrt(np.diag(S)[k])
                    worst = int(np.argmax(score))
                    rejected.append(names[g][int(k[worst] - starts[g])])
                    keeps[g] = np.delete(k, worst)
                    failed = changed = True
            if not failed:
                break
        if not changed:
            return None, rejected
        mask = np.zeros(int(starts[-1]), dtype=bool)
        for k in keeps:
            mask[k] = True
        return mask, rejected

    def predict(self, t_ns: int) -> None:
        """Propagate to ``t_ns`` with the process model (no-op for the first message)."""
        if self.t_ns is not None:
            dt = (t_ns - self.t_ns) * 1e-9
            if dt > 0:
                FQ = self._process.get(t_ns - self.t_ns)
                if FQ is None:
                    if len(self._process) > PROCESS_CACHE_SIZE:
                        self._process.clear()
                    FQ = self._process[t_ns - self.t_ns] = self.layout.process(dt)
                F, Q = FQ
                if self.adaptive is not None:
                    Q = self.adaptive.process(Q)
                self.ekf.F = F
                self.ekf.Q = Q
                self.ekf.predict()
                self.ekf.P = symmetrize(self.ekf.P)
        self.t_ns = t_ns

    def fuse(self, measurement: Measurement) -> TrackEstimate:
        """Fuse one :class:`~iscr_fusion.estimation.types.Measurement` (a strings or a joints message)."""
        if measurement.kind == "strings":
            est = self.update(measurement.t_ns, strings=measurement.readings)
        else:
            est = self.update(measurement.t_ns, joints=measurement.readings)
        return self.health.after(measurement, est)  # covariance repair, divergence recovery

    def update(self, t_ns: int, strings: dict[str, float] | None = None,
               joints: dict[str, float] | None = None) -> TrackEstimate:
        """Fuse one message at ``t_ns`` [ns]: ``strings`` and ``joints`` map names to readings."""
        t_ns = int(t_ns)
        if self.t_ns is not None and t_ns < self.t_ns:
            self.counts["refused"] += 1
            warnings.warn(f"message at t = {t_ns} ns is older than the last one ({self.t_ns} ns): refused",
                          RuntimeWarning, stacklevel=2)
            return self._estimate(self.t_ns, refused=True)
        readings = {**strings, **joints} if strings and joints else (strings or joints or {})
        self.predict(t_ns)
        groups, unknown, skipped = self.suite.split(readings)
        self.counts["skipped"] += skipped
        self.counts["unknown"] += len(unknown)
        if not groups:
            self.health.innovation(_NONE, _NONE_S)
            return self._estimate(t_ns, skipped=skipped)
        x_prior = np.array(self.ekf.x, dtype=float)
        P = self.ekf.P
        stack = self.suite.stacked(groups)
        h0, H0 = stack.evaluate(x_prior)
        names = [g[1] for g in groups]
        z = np.concatenate([g[2] for g in groups]) if len(groups) > 1 else groups[0][2]
        r = stack.sigma ** 2
        PHt = P @ H0.T
        S0 = H0 @ PHt
        S0.flat[:: len(r) + 1] += r
        y0 = z - h0
        if self.adaptive is not None:  # before the gate: every reading counts
            edges = np.cumsum([0, *stack.sizes])
            self.adaptive.observe(groups, [Evaluation(nm, h0[a:b], H0[a:b], stack.sigma[a:b])
                                           for nm, a, b in zip(names, edges[:-1], edges[1:])], P)
        self.health.innovation(y0, S0)  # the prior's innovations of every reading, before the gate
        rejected: list[str] = []
        if self.gate is not None:
            keep, rejected = self._gate(stack.sizes, names, S0, y0)
            if keep is not None:
                self.counts["rejected"] += len(rejected)
                if not keep.any():
                    return self._estimate(t_ns, rejected=rejected, skipped=skipped)
                z, h0, H0, r, y0, PHt = z[keep], h0[keep], H0[keep], r[keep], y0[keep], PHt[:, keep]
                S0 = S0[np.ix_(keep, keep)]
                flat = [n for nm in names for n in nm]
                accepted = [n for n, k in zip(flat, keep) if k]
            else:
                accepted = [n for nm in names for n in nm]
        else:
            accepted = [n for nm in names for n in nm]
        if self.iterations == 1:
            x, Pn, nis = joseph_update(x_prior, P, H0, PHt, S0, y0, r)
        else:
            x, Pn, nis = self._iterated(x_prior, P, stack, keep if self.gate is not None else None, z, h0, H0, r,
                                        S0, y0)
        self.ekf.x = x
        self.ekf.P = Pn
        self.ekf.y = y0
        self.ekf.S = S0
        self.ekf.x_post = x.copy()
        self.ekf.P_post = Pn.copy()
        self.counts["updates"] += 1
        self.counts["readings"] += len(accepted)
        return self._estimate(t_ns, nis=nis, nis_dof=len(accepted), rejected=rejected, skipped=skipped,
                              innovations=dict(zip(accepted, y0.tolist())),
                              predicted=dict(zip(accepted, h0.tolist())))

    def _iterated(self, x_prior: Array, P: Array, stack: StackedSensors, keep: NDArray[np.bool_] | None, z: Array,
                  h0: Array, H0: Array, r: Array, S0: Array, y0: Array) -> tuple[Array, Array, float]:
        """The iterated update: relinearise at ``x_i`` until no state moves more than
        :data:`IEKF_STEP_TOL`, then the Joseph update with ``H(x_i)`` and the prediction
        linearised at ``x_i`` evaluated at ``x^-``; NIS with the prior ``S``."""
        R = np.diag(r)
        h, H = h0, H0
        xi = x_prior
        for _ in range(self.iterations - 1):
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            xn = x_prior + K @ (z - h - H @ (x_prior - xi))
            if np.max(np.abs(xn - xi)) < IEKF_STEP_TOL:
                break  # h, H stay those at xi: the update below then lands on xn
            xi = xn
            h, H = stack.evaluate(xi)
            if keep is not None:
                h, H = h[keep], H[keep]
        lin = h + H @ (x_prior - xi)  # prediction linearised at xi, evaluated at x^-
        PHt = P @ H.T
        S = H @ PHt + R
        x, Pn, _ = joseph_update(x_prior, P, H, PHt, S, z - lin, r)
        nis = float(y0 @ np.linalg.solve(S0, y0))
        return x, Pn, nis


def gate_blocks(sizes: list[int]) -> tuple[IntArray, NDArray[np.bool_]]:
    """Index arrays that cut the groups' diagonal blocks out of ``S`` in one go: ``rows`` (G, m)
    (padded with row 0) and the padding mask (G, m, m) (identity there)."""
    m = max(sizes)
    rows = np.zeros((len(sizes), m), dtype=np.int64)
    pad = np.ones((len(sizes), m, m), dtype=bool)
    start = 0
    for g, c in enumerate(sizes):
        rows[g, :c] = np.arange(start, start + c)
        pad[g, :c, :c] = False
        start += c
    return rows, pad


_EYES: dict[int, Array] = {}


def _eye(n: int) -> Array:
    I = _EYES.get(n)
    if I is None:
        I = _EYES[n] = np.eye(n)
        I.flags.writeable = False
    return I


def joseph_update(x: Array, P: Array, H: Array, PHt: Array, S: Array, y: Array, r: Array) -> tuple[Array, Array, float]:
    """The EKF update in Joseph form (the arithmetic of filterpy's ``ExtendedKalmanFilter.update``):

    ``K = P H^T S^-1``, ``x+ = x + K y``, ``P+ = (I - K H) P (I - K H)^T + K R K^T`` (symmetrised),
    with ``S = H P H^T + R``, ``R = diag(r)``; one Cholesky solve (LAPACK ``dposv``) gives ``K``
    and the NIS ``y^T S^-1 y``.
    """
    n = len(x)
    rhs = np.concatenate([PHt.T, y[:, None]], axis=1)
    _, Z, info = dposv(S, rhs)  # Cholesky solve: S is symmetric positive definite
    if info != 0:  # not numerically positive definite: a general solve
        Z = np.linalg.solve(S, rhs)
    K = Z[:, :n].T
    I_KH = _eye(n) - K @ H
    Pn = I_KH @ P @ I_KH.T + (K * r) @ K.T
    return x + K @ y, symmetrize(Pn), float(y @ Z[:, n])
