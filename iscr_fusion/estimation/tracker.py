"""Online EKF tracking (filterpy): the streaming API behind ``iscr-fusion track``.

Each call of :meth:`Tracker.update` predicts the state to the message time with the process
model (random walk or constant velocity, :class:`~iscr_fusion.models.StateLayout`), then updates
it with the readings the message carries (asynchronous sensors), through filterpy's
``ExtendedKalmanFilter`` (Joseph-form covariance update, symmetrised afterwards).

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

import warnings
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.stats import chi2

from .._typing import Array
from ..conventions import DEFAULT_GATE, POINTS_PER_SEGMENT
from ..kinematics.robot import Robot
from .health import HealthMonitor
from .models import Evaluation, Model, SensorSuite, StateLayout
from .propagate import backbone_with_covariance, symmetrize, tip_with_covariance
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
    _tip: tuple[Array, Array] | None = field(default=None, repr=False)

    @property
    def q(self) -> Array:
        """Robot state (joint angles, coefficients)."""
        return self.mean[: self.n_q]

    def _tip_pair(self) -> tuple[Array, Array]:
        if self._tip is None:
            self._tip = tip_with_covariance(self.robot, self.q, self.cov[: self.n_q, : self.n_q])
        return self._tip

    @property
    def tip(self) -> Array:
        """Tip pose (4x4), base frame."""
        return self.robot.tip(self.q) if self._tip is None else self._tip[0]

    @property
    def tip_cov(self) -> Array:
        """6x6 tip covariance (``datasets/README.md`` section 4)."""
        return self._tip_pair()[1]

    def backbone(self, points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
        """Backbone frames (N, 4, 4) and 3x3 position covariances (N, 3, 3)."""
        return backbone_with_covariance(self.robot, self.q, self.cov[: self.n_q, : self.n_q], points_per_segment)


class Tracker:
    """Causal EKF over the estimation state of :class:`~iscr_fusion.models.StateLayout`.

    Parameters
    ----------
    robot : the robot description.
    motion : ``random_walk`` or ``constant_velocity``.
    tendon_bias : estimate a bias per tendon that has ``bias_sigma``.
    gate : chi-square probability of the per-group gate (None: no gating).
    iterations : 1 for the EKF, more for the iterated EKF (large bends).
    """

    def __init__(self, robot: Robot, motion: str = "random_walk", tendon_bias: bool = False,
                 gate: float | None = DEFAULT_GATE, iterations: int = 1) -> None:
        self.robot = robot
        self.layout = StateLayout(robot, motion, tendon_bias)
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
                             predicted or {})

    def _gate(self, groups: list[tuple[Model, list[str], Array]], evs: list[Evaluation],
              keeps: list[NDArray[np.bool_]], P: Array) -> list[str]:
        """Chi-square gate per group, all groups in one batched solve per round; updates ``keeps``.

        ``S_g = H_g P H_g^T + R_g``; a failing group loses its reading with the largest
        ``|y_i| / sqrt(S_ii)`` and is tested again in the next round.
        """
        rejected: list[str] = []
        counts = [len(k) for k in keeps]
        ys = [z - ev.h for (_, _, z), ev in zip(groups, evs)]
        while True:
            active = [g for g, c in enumerate(counts) if c]
            if not active:
                return rejected
            m = max(counts[g] for g in active)
            S = np.tile(np.eye(m), (len(active), 1, 1))
            Y = np.zeros((len(active), m))
            for a, g in enumerate(active):
                c, k, ev = counts[g], keeps[g], evs[g]
                full = c == len(k)
                Hk = ev.H if full else ev.H[k]
                S[a, :c, :c] = Hk @ P @ Hk.T + np.diag((ev.sigma if full else ev.sigma[k]) ** 2)
                Y[a, :c] = ys[g] if full else ys[g][k]
            d2 = np.einsum("ai,ai->a", Y, np.linalg.solve(S, Y[..., None])[..., 0])
            failed = False
            for a, g in enumerate(active):
                c = counts[g]
                if not d2[a] <= self._threshold(c):  # NaN fails too
                    score = np.abs(Y[a, :c]) / np.sqrt(np.diag(S[a])[:c])
                    worst = np.flatnonzero(keeps[g])[int(np.argmax(score))]
                    keeps[g][worst] = False
                    counts[g] -= 1
                    rejected.append(groups[g][1][worst])
                    failed = True
            if not failed:
                return rejected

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
        readings = {**(strings or {}), **(joints or {})}
        self.predict(t_ns)
        groups, unknown, skipped = self.suite.split(readings)
        self.counts["skipped"] += skipped
        self.counts["unknown"] += len(unknown)
        x_prior = self.ekf.x.copy()
        P = self.ekf.P
        evs = [model.evaluate(x_prior, names) for model, names, _ in groups]
        self.health.innovation(groups, evs, P)
        keeps = [np.ones(len(names), dtype=bool) for _, names, _ in groups]
        rejected: list[str] = []
        if self.gate is not None and groups:
            rejected = self._gate(groups, evs, keeps, P)
        accepted_z: list[Array] = []
        accepted_names: list[str] = []
        kept: list[tuple[Model, list[str], Evaluation, NDArray[np.bool_]]] = []
        for (model, names, z), ev, k in zip(groups, evs, keeps):
            if k.all():
                accepted_z.append(z)
                accepted_names += names
                kept.append((model, names, ev, k))
            elif k.any():
                accepted_z.append(z[k])
                sub = [n for n, kk in zip(names, k) if kk]
                accepted_names += sub
                kept.append((model, sub, ev, k))
        self.counts["rejected"] += len(rejected)
        if not accepted_names:
            return self._estimate(t_ns, rejected=rejected, skipped=skipped)
        z = np.concatenate(accepted_z)
        sel = [(ev.h, ev.H, ev.sigma) if k.all() else (ev.h[k], ev.H[k], ev.sigma[k]) for _, _, ev, k in kept]
        h0 = np.concatenate([a for a, _, _ in sel])
        H0 = np.vstack([b for _, b, _ in sel])
        sig = np.concatenate([c for _, _, c in sel])
        R = np.diag(sig**2)
        h, H = h0, H0
        xi = x_prior
        for _ in range(self.iterations - 1):  # IEKF iterates
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            xn = x_prior + K @ (z - h - H @ (x_prior - xi))
            if np.max(np.abs(xn - xi)) < IEKF_STEP_TOL:
                break  # h, H stay those at xi: the update below then lands on xn
            xi = xn
            parts = [m.evaluate(xi, nm) for m, nm, _, _ in kept]
            h = np.concatenate([p.h for p in parts])
            H = np.vstack([p.H for p in parts])
        y0 = z - h0
        # NIS with the prior innovation covariance S = H P^- H^T + R: filterpy's documented ``S``
        # (set by every version's update) when H is the prior's, else computed here
        S0 = None if self.iterations == 1 else H0 @ P @ H0.T + R
        lin = h + H @ (x_prior - xi)  # prediction linearised at xi, evaluated at x^-
        self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: lin, R=R)
        nis = float(y0 @ np.linalg.solve(self.ekf.S if S0 is None else S0, y0))
        self.ekf.P = symmetrize(self.ekf.P)
        self.counts["updates"] += 1
        self.counts["readings"] += len(accepted_names)
        return self._estimate(t_ns, nis=nis, nis_dof=len(accepted_names), rejected=rejected, skipped=skipped,
                              innovations=dict(zip(accepted_names, y0.tolist())),
                              predicted=dict(zip(accepted_names, h0.tolist())))
