"""Online EKF tracking with filterpy's ``ExtendedKalmanFilter``: the estimator behind ``iscr-fusion track``.

Each call of :meth:`Tracker.update` predicts the state to the message time with the process
model (random walk or constant velocity, :class:`~iscr_fusion.estimation.models.StateLayout`),
then updates it with the readings the message carries (asynchronous sensors).  The filter is
filterpy's: ``tracker.ekf.x`` (1-D, ``(n,)``) and ``tracker.ekf.P`` are the state and its
covariance, ``ekf.predict()`` propagates them (``P = F P F^T + Q``, then symmetrised) and
``ekf.update(z, HJacobian, Hx, R)`` updates them in Joseph form,
``K = P H^T S^-1``, ``x^+ = x + K (z - h)``, ``P^+ = (I - K H) P (I - K H)^T + K R K^T``
(then symmetrised), leaving ``ekf.y``, ``ekf.S``, ``ekf.K``, ``ekf.x_post``, ``ekf.P_post`` as
filterpy does.  All readings of a message are evaluated in one stacked call
(:meth:`~iscr_fusion.estimation.models.SensorSuite.stacked`): both callables return that one
evaluation.  Before the update, ``S = H P H^T + R`` of the same ``H`` feeds the gate, the
adaptive noise and the health check.  ``x``, ``z`` and ``h`` are 1-D throughout (filterpy's
shape pitfall: a column ``x`` with a 1-D ``z`` broadcasts silently).

Faults:
* *Gating.* Per sensor group (a segment's strings, its tendons, the encoders), the normalised
  innovation squared ``y^T S^-1 y`` is compared with the chi-square quantile ``gate`` for the
  group's size; while it fails, the reading with the largest ``|y_i| / sqrt(S_ii)`` is rejected.
  filterpy's update then takes the readings that are kept.
* NaN/inf readings and readings beyond their geometric bound are skipped and counted; unknown
  names are ignored and counted (both by :meth:`~iscr_fusion.estimation.models.SensorSuite.split`).
* Sensor faults (:mod:`~iscr_fusion.estimation.faults`, :attr:`Tracker.faults`): every sensor's
  readings and prior innovations are watched over a window; a sensor found stuck, at its
  geometric bound or with inconsistent innovations is isolated (its readings left out by name,
  counted as ``isolated``) until it recovers.
* Numerical health (:mod:`~iscr_fusion.estimation.health`, after every :meth:`Tracker.fuse`): a
  covariance that is not symmetric positive definite is repaired and counted; a filter whose
  NIS stays above its 99.9% bound is reported and re-initialised from the static solve.  A state
  that is no longer finite is not updated (its innovation covariance is not finite either): the
  health check re-initialises it.  An innovation covariance that scipy finds ill-conditioned when
  filterpy inverts it is counted (``ill_conditioned``); one it finds singular skips the update
  (``singular``; the divergence check re-initialises a filter that stays so).
* A message older than the previous one is refused (the estimate is unchanged) with an
  :class:`OlderMessageWarning`; the online session (:mod:`~iscr_fusion.estimation.online`) counts
  it instead.
* During a dropout only the prediction runs, so the covariance grows with ``Q`` until readings return.

The iterated update (``iterations > 1``, an IEKF) relinearises the measurement model at the
iterate ``x_i``, ``x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i))``, until no state moves
more than :data:`IEKF_STEP_TOL`; its last step is filterpy's update with ``H(x_i)`` and ``Hx``
returning the prediction linearised at ``x_i``, ``h(x_i) + H_i (x^- - x_i)``.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.linalg import LinAlgWarning, lapack
from scipy.stats import chi2

from .._typing import Array, IntArray
from ..conventions import DEFAULT_GATE, MOTIONS, POINTS_PER_SEGMENT
from ..kinematics.robot import Robot
from .adaptive import AdaptiveProcessNoise
from .faults import FaultConfig, SensorFaultMonitor, normalised_innovations
from .health import HealthConfig, HealthMonitor
from .kalman import innovation_covariance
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
WELL_CONDITIONED = 1e-3 / float(np.finfo(float).eps)
"""Innovation covariances whose condition-number bound is below this cannot make scipy warn (a margin
of 1e3 over scipy's threshold ``rcond < eps``; :meth:`Tracker._filterpy_update`)."""


class OlderMessageWarning(RuntimeWarning):
    """A message older than the last one fused was refused (the tracker's only warning)."""


@dataclass(frozen=True)
class TrackerParams:
    """How a :class:`Tracker` filters (the one way to configure one).

    Parameters
    ----------
    motion : process model, ``random_walk`` or ``constant_velocity``
        (:class:`~iscr_fusion.estimation.models.StateLayout`).
    tendon_bias : estimate a bias per tendon that has ``bias_sigma``.
    gate : chi-square probability of the per-group gate, in (0, 1); None: no gating.
    iterations : 1 for the EKF, more for the iterated EKF (large bends).
    adaptive : adapt the process noise to the recent innovations
        (:class:`~iscr_fusion.estimation.adaptive.AdaptiveProcessNoise`).
    health : settings of the numerical health monitor
        (:class:`~iscr_fusion.estimation.health.HealthConfig`).
    faults : settings of the per-sensor fault detection and isolation
        (:class:`~iscr_fusion.estimation.faults.FaultConfig`).
    """

    motion: str = "random_walk"
    tendon_bias: bool = False
    gate: float | None = DEFAULT_GATE
    iterations: int = 1
    adaptive: bool = False
    health: HealthConfig = field(default_factory=HealthConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, not {self.motion!r}")
        if self.gate is not None and not 0.0 < self.gate < 1.0:
            raise ValueError(f"gate must be a probability in (0, 1) or None, not {self.gate!r}")
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise ValueError(f"iterations must be a whole number >= 1, not {self.iterations!r}")


@dataclass(kw_only=True)
class TrackEstimate:
    """The tracker's estimate after one message (built by keyword).

    Attributes
    ----------
    t_ns : time [ns].  mean, cov : estimation state (``layout.names``) and covariance.
    robot : the description.  n_q : size of the robot state ``q`` (the first entries of ``mean``).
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
    _tip: tuple[Array, Array] | None = field(default=None, init=False, repr=False, compare=False)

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
    """Causal EKF over the estimation state of :class:`~iscr_fusion.estimation.models.StateLayout`
    (see the module docstring).

    Parameters
    ----------
    robot : the robot description.
    params : how it filters (:class:`TrackerParams`, also ``Tracker.Params``).
    """

    Params: ClassVar[type[TrackerParams]] = TrackerParams

    def __init__(self, robot: Robot, params: TrackerParams | None = None) -> None:
        self.params = p = params if params is not None else TrackerParams()
        self.robot = robot
        self.layout = StateLayout(robot, p.motion, p.tendon_bias)
        self.strain = strain_columns(robot, self.layout.names)
        self.suite = SensorSuite(self.layout)
        n = self.layout.size
        self.ekf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
        x0, P0 = self.layout.prior()
        self.ekf.x = x0.copy()
        self.ekf.P = P0.copy()
        self.t_ns: int | None = None
        self.counts = {"updates": 0, "refused": 0, "skipped": 0, "rejected": 0, "unknown": 0, "readings": 0}
        self._thresholds: dict[int, float] = {}
        self._process: dict[int, tuple[Array, Array]] = {}
        self.adaptive = AdaptiveProcessNoise(self.layout) if p.adaptive else None
        self._blocks: dict[tuple[int, ...], tuple[IntArray, Array, Array]] = {}
        self.faults = SensorFaultMonitor(self.suite, p.faults)
        self.health = HealthMonitor(self, p.health)

    def reset(self, mean: Array | None = None, cov: Array | None = None) -> None:
        """Restart from the prior (or from ``mean``, ``cov``)."""
        x0, P0 = self.layout.prior()
        self.ekf.x = (x0 if mean is None else np.asarray(mean, dtype=float)).copy()
        self.ekf.P = (P0 if cov is None else np.asarray(cov, dtype=float)).copy()
        self.t_ns = None

    def _threshold(self, dof: int) -> float:
        th = self._thresholds.get(dof)
        if th is None:
            gate = self.params.gate
            th = float(chi2.ppf(gate, dof)) if gate is not None else np.inf
            self._thresholds[dof] = th
        return th

    def _estimate(self, t_ns: int, *, nis: float | None = None, nis_dof: int = 0, rejected: list[str] | None = None,
                  skipped: int = 0, refused: bool = False, innovations: dict[str, float] | None = None,
                  predicted: dict[str, float] | None = None) -> TrackEstimate:
        """The estimate now: copies of the filter's mean and covariance, with the update's diagnostics."""
        return TrackEstimate(t_ns=t_ns, mean=np.array(self.ekf.x, dtype=float), cov=np.array(self.ekf.P, dtype=float),
                             robot=self.robot, n_q=self.layout.n_q, nis=nis, nis_dof=nis_dof, rejected=rejected or [],
                             skipped=skipped, refused=refused, innovations=innovations or {},
                             predicted=predicted or {}, strain=self.strain)

    def _gate(self, sizes: list[int], names: list[list[str]], S: Array, y: Array) -> tuple[NDArray[np.bool_] | None,
                                                                                          list[str]]:
        """Chi-square gate per group.

        ``S = H P H^T + R`` of all the readings (its diagonal blocks are the groups'
        ``S_g = H_g P H_g^T + R_g``), ``y`` their innovations.  The first round takes every group's
        ``d_g^2 = y_g^T S_g^-1 y_g`` from one Cholesky solve of the block-diagonal part of ``S``
        (LAPACK ``dposv``); a failing group loses its reading with the largest ``|y_i| / sqrt(S_ii)``
        and is tested again in the next round (all groups in one batched solve per round).  Returns
        the mask of the kept rows (None when all are kept) and the rejected names.
        """
        rejected: list[str] = []
        blocks = self._blocks.get(tuple(sizes))
        if blocks is None:
            group = np.repeat(np.arange(len(sizes)), sizes)
            blocks = self._blocks[tuple(sizes)] = (np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                                                   (group[:, None] == group[None, :]).astype(float),
                                                   np.array([self._threshold(c) for c in sizes]))
        starts, within, thresholds = blocks
        _, Z, info = lapack.dposv(S * within, y, lower=1)  # S_g^-1 y_g of every group at once
        if info == 0 and np.all(np.add.reduceat(y * Z, starts[:-1]) <= thresholds):  # the usual case
            return None, rejected  # (NaN fails, as does a block that is not positive definite: below)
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

    def fuse(self, measurement: Measurement, *, warn: bool = True) -> TrackEstimate:
        """Fuse one :class:`~iscr_fusion.estimation.types.Measurement` (a strings or a joints message),
        then check the filter's health; ``warn``: an :class:`OlderMessageWarning` for a refused message."""
        if measurement.kind == "strings":
            est = self.update(measurement.t_ns, strings=measurement.readings, warn=warn)
        else:
            est = self.update(measurement.t_ns, joints=measurement.readings, warn=warn)
        return self.health.after(measurement, est)  # covariance repair, divergence recovery

    def update(self, t_ns: int, strings: dict[str, float] | None = None,
               joints: dict[str, float] | None = None, *, warn: bool = True) -> TrackEstimate:
        """Fuse one message at ``t_ns`` [ns]: ``strings`` and ``joints`` map names to readings.

        A message older than the last one is refused (counted, the estimate unchanged) with an
        :class:`OlderMessageWarning` when ``warn``."""
        t_ns = int(t_ns)
        if self.t_ns is not None and t_ns < self.t_ns:
            self.counts["refused"] += 1
            if warn:
                warnings.warn(f"message at t = {t_ns} ns is older than the last one ({self.t_ns} ns): refused",
                              OlderMessageWarning, stacklevel=2)
            return self._estimate(self.t_ns, refused=True)
        readings = {**strings, **joints} if strings and joints else (strings or joints or {})
        self.predict(t_ns)
        groups, unknown, skipped = self.suite.split(readings)
        self.counts["skipped"] += skipped
        self.counts["unknown"] += len(unknown)
        if not groups:
            self.faults.observe(t_ns, readings)  # the bound and stuck tests see every reading
            self.health.innovation(_NONE, _NONE_S)
            return self._estimate(t_ns, skipped=skipped)
        ekf = self.ekf
        x_prior = ekf.x
        stack = self.suite.stacked(groups)
        h, H = stack.evaluate(x_prior)  # the message's one evaluation: the gate's and filterpy's
        z = np.concatenate([g[2] for g in groups]) if len(groups) > 1 else groups[0][2]
        r = stack.sigma ** 2
        _, S = innovation_covariance(ekf.P, H, r)
        y = z - h
        isolated = self.faults.observe(t_ns, readings, stack.names, normalised_innovations(y, S)
                                       if self.faults.config.enabled else None,
                                       z if not skipped and not unknown else None)
        if isolated:  # leave the isolated sensors out by name (estimation.faults), then as before
            groups = [(m, [nm for nm in g_names if nm not in isolated],
                       zg[[nm not in isolated for nm in g_names]]) for m, g_names, zg in groups]
            groups = [g for g in groups if g[1]]
            self.counts["isolated"] = self.counts.get("isolated", 0) + len(isolated)
            if not groups:
                self.health.innovation(_NONE, _NONE_S)
                return self._estimate(t_ns, skipped=skipped)
            stack = self.suite.stacked(groups)
            h, H = stack.evaluate(x_prior)
            z = np.concatenate([g[2] for g in groups]) if len(groups) > 1 else groups[0][2]
            r = stack.sigma ** 2
            _, S = innovation_covariance(ekf.P, H, r)
            y = z - h
        names = [g[1] for g in groups]
        if self.adaptive is not None:  # before the gate: every reading counts
            edges = np.cumsum([0, *stack.sizes])
            self.adaptive.observe(groups, [Evaluation(nm, h[a:b], H[a:b], stack.sigma[a:b])
                                           for nm, a, b in zip(names, edges[:-1], edges[1:])], ekf.P)
        self.health.innovation(y, S)  # the prior's innovations of every reading, before the gate
        accepted = [n for nm in names for n in nm]
        rejected: list[str] = []
        keep: NDArray[np.bool_] | None = None
        if self.params.gate is not None:
            keep, rejected = self._gate(stack.sizes, names, S, y)
            if keep is not None:
                self.counts["rejected"] += len(rejected)
                if not keep.any():
                    return self._estimate(t_ns, rejected=rejected, skipped=skipped)
                z, h, H, r, y = z[keep], h[keep], H[keep], r[keep], y[keep]
                S = S[np.ix_(keep, keep)]
                accepted = [n for n, k in zip(accepted, keep) if k]
        R = np.diag(r)
        try:
            if self.params.iterations == 1:
                self._filterpy_update(z, H, h, R, len(r) * float(np.trace(S)) / float(r.min()))
                nis = float(ekf.y @ ekf.SI @ ekf.y)
            else:
                Hi, lin = self._relinearised(x_prior, ekf.P, stack, keep, z, h, H, R)
                self._filterpy_update(z, Hi, lin, R, np.inf)  # S at the iterate: no bound at hand
                nis = float(y @ np.linalg.solve(S, y))  # the NIS at the prior (the EKF's)
        except np.linalg.LinAlgError:  # S numerically singular: no update (counted; the health check
            self.counts["singular"] = self.counts.get("singular", 0) + 1  # re-initialises a filter that stays so)
            return self._estimate(t_ns, rejected=rejected, skipped=skipped)
        except ValueError:  # scipy refuses a non-finite S: a non-finite state (or iterate), which the
            if np.isfinite(ekf.S).all():  # health check re-initialises (anything else is a bug: raised)
                raise
            return self._estimate(t_ns, rejected=rejected, skipped=skipped)
        ekf.P = symmetrize(ekf.P)
        self.counts["updates"] += 1
        self.counts["readings"] += len(accepted)
        return self._estimate(t_ns, nis=nis, nis_dof=len(accepted), rejected=rejected, skipped=skipped,
                              innovations=dict(zip(accepted, y.tolist())), predicted=dict(zip(accepted, h.tolist())))

    def _filterpy_update(self, z: Array, H: Array, h: Array, R: Array, cond_bound: float) -> None:
        """filterpy's ``ekf.update(z, HJacobian, Hx, R)`` with callables returning ``H`` and ``h`` (the
        message's one evaluation).

        filterpy inverts ``S`` with scipy, which warns (``LinAlgWarning``) when its estimate of the
        reciprocal condition number ``rcond_1(S)`` is below the machine epsilon: that is counted
        (``counts["ill_conditioned"]``, in the summary) instead of shown, as the health check answers
        what it leads to; any other warning passes on.  ``cond_bound`` bounds ``cond_1(S)``: for
        ``S = H P H^T + diag(r)`` with ``P`` positive semi-definite (as the health check keeps it),
        ``lambda_min >= min r`` and ``lambda_max <= tr S``, so
        ``cond_1 <= m cond_2 <= m tr(S) / min(r)``, and scipy's estimate of ``rcond_1`` is at least
        the true one; below :data:`WELL_CONDITIONED` (1e-3 / eps) scipy cannot warn, and the update
        runs without the warnings machinery (what that saves: ``benchmarks/README.md``)."""
        if cond_bound < WELL_CONDITIONED:  # the usual case (NaN fails the test)
            self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=R)
            return
        with warnings.catch_warnings(record=True) as seen:  # around this one call only
            warnings.simplefilter("always")
            self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=R)
        for w in seen:
            if issubclass(w.category, LinAlgWarning):
                self.counts["ill_conditioned"] = self.counts.get("ill_conditioned", 0) + 1
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)

    def _relinearised(self, x_prior: Array, P: Array, stack: StackedSensors, keep: NDArray[np.bool_] | None,
                      z: Array, h: Array, H: Array, R: Array) -> tuple[Array, Array]:
        """The IEKF's iterations from ``h = h(x^-)``, ``H = H(x^-)`` (the kept rows): relinearise at
        ``x_i`` until no state moves more than :data:`IEKF_STEP_TOL`; returns ``H(x_i)`` and the
        prediction linearised at ``x_i`` and evaluated at ``x^-``, ``h(x_i) + H(x_i) (x^- - x_i)``,
        for filterpy's update (which then lands on ``x_{i+1}``)."""
        xi = x_prior
        for _ in range(self.params.iterations - 1):
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            xn = x_prior + K @ (z - h - H @ (x_prior - xi))
            if np.max(np.abs(xn - xi)) < IEKF_STEP_TOL:
                break  # h, H stay those at xi: the update then lands on xn
            xi = xn
            h, H = stack.evaluate(xi)
            if keep is not None:
                h, H = h[keep], H[keep]
        return H, h + H @ (x_prior - xi)
