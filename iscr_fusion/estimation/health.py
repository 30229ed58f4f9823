"""Numerical health of the EKF at run time: covariance repairs and divergence recovery.

:class:`HealthMonitor` watches every :meth:`~iscr_fusion.estimation.tracker.Tracker.fuse`:

* *Covariance.*  After each message the covariance ``P`` must be symmetric positive definite
  (a Cholesky factorisation must succeed) and the mean finite.  A ``P`` that fails is repaired:
  symmetrised, its eigenvalues raised to ``floor = max(eps_rel * lambda_max, eps_abs)``
  (:attr:`HealthConfig.eigen_floor_rel`, :attr:`HealthConfig.eigen_floor_abs`) and rebuilt,
  ``P = V diag(max(lambda, floor)) V^T``; each repair is counted (``covariance_repairs``).  A
  non-finite mean or covariance cannot be repaired: the filter is re-initialised (below).
* *Divergence.*  Before the gate, the normalised innovation squared of *all* the message's
  finite readings at the prior, ``d^2 = y^T S^-1 y`` with ``y = z - h(x^-)`` and
  ``S = H P^- H^T + R`` (``dof`` = readings), is compared with its chi-square quantile
  :attr:`HealthConfig.probability` (99.9%).  The gate alone cannot recover a filter whose
  state has run away: it rejects the very readings that would correct it.  When every update
  of one kind of message (strings, or joints) for :attr:`HealthConfig.window_s` seconds (and at
  least :attr:`HealthConfig.min_updates` of them) is above the bound -- the filter disagrees
  with one of its sensor streams for good, whatever the other says -- the filter is reported
  (``diverged``, with the time in :attr:`HealthMonitor.events`) and re-initialised from the static solve
  (:func:`~iscr_fusion.estimation.static.solve_shape` with the prior, from the straight shape)
  of the latest strings and joints readings of the sensors not isolated
  (:mod:`~iscr_fusion.estimation.faults`; their innovation windows start again): the robot state
  and its covariance from the solve, rates and biases from the prior.  The window then starts again.  A tracker with
  adaptive process noise (``TrackerParams(adaptive=True)``) answers a sustained excess by
  itself, raising its process noise over its covariance-matching window: its divergence needs
  that window's updates (:data:`~iscr_fusion.estimation.adaptive.WINDOW`) more above the
  bound, so a change of pace is adapted to, not re-initialised.

A consistent filter exceeds its 99.9% bound on 1 update in 1,000, so ``min_updates``
consecutive exceedances are, by chance, ``1e-3^min_updates``: never a false alarm in practice.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np
from scipy.linalg import lapack
from scipy.stats import chi2

from .._typing import Array
from ..kinematics.robot import Robot
from .models import StateLayout
from .static import solve_shape
from .types import Measurement


class _Estimate(Protocol):
    """What the monitor reads of a :class:`~iscr_fusion.estimation.tracker.TrackEstimate`."""

    t_ns: int
    mean: Array
    cov: Array
    refused: bool
    nis: float | None
    nis_dof: int
    rejected: list[str]


E = TypeVar("E", bound=_Estimate)


class _Tracked(Protocol):
    """What the monitor uses of a :class:`~iscr_fusion.estimation.tracker.Tracker`."""

    robot: Robot
    layout: StateLayout
    ekf: Any
    counts: dict[str, int]
    t_ns: int | None

    def reset(self, mean: Array | None = None, cov: Array | None = None) -> None: ...

DIVERGENCE_PROBABILITY = 0.999
"""Chi-square quantile that an update's NIS must exceed to count towards a divergence."""
DIVERGENCE_WINDOW_S = 1.0
"""How long every update must exceed it before the filter is re-initialised [s]."""
DIVERGENCE_MIN_UPDATES = 5
"""Updates above the bound needed as well (a slow sensor must not trigger on one message)."""


@dataclass(frozen=True)
class HealthConfig:
    """Settings of :class:`HealthMonitor` (see the module docstring).

    probability : NIS quantile of the divergence test.  window_s : sustained period [s].
    min_updates : updates above the bound needed within it.  reinitialise : re-initialise a
    diverged filter (else only report it).  eigen_floor_rel, eigen_floor_abs : the repair's
    eigenvalue floor, relative to the largest eigenvalue and absolute [state units^2].
    """

    probability: float = DIVERGENCE_PROBABILITY
    window_s: float = DIVERGENCE_WINDOW_S
    min_updates: int = DIVERGENCE_MIN_UPDATES
    reinitialise: bool = True
    eigen_floor_rel: float = 1e-12
    eigen_floor_abs: float = 1e-18


def repaired_covariance(P: Array, floor_rel: float = 1e-12, floor_abs: float = 1e-18) -> Array | None:
    """``P`` made symmetric positive definite (eigenvalues floored), or None if not finite."""
    if not np.all(np.isfinite(P)):
        return None
    S = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(S)
    floor = max(floor_rel * float(np.max(np.abs(w))) if w.size else 0.0, floor_abs)
    out: Array = (V * np.maximum(w, floor)) @ V.T
    return 0.5 * (out + out.T)


def is_spd(P: Array) -> bool:
    """Whether a Cholesky factorisation of ``P`` (LAPACK ``dpotrf``) succeeds with a finite factor
    (the tracker keeps ``P`` symmetric; the factorisation reads its lower triangle)."""
    L, info = lapack.dpotrf(P, lower=1, clean=0)
    return info == 0 and math.isfinite(float(np.trace(L)))  # a NaN anywhere in P reaches the diagonal of L


@dataclass
class HealthMonitor:
    """Checks a :class:`~iscr_fusion.estimation.tracker.Tracker` after every message (module docstring).

    ``events`` lists ``(t_ns, what)`` of every repair and re-initialisation; the counts go to the
    tracker's ``counts`` (``covariance_repairs``, ``diverged``), which the summary prints.
    """

    tracker: _Tracked
    config: HealthConfig = field(default_factory=HealthConfig)
    events: list[tuple[int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._pending: tuple[Array, Array] | None = None
        self._above: dict[str, tuple[int, int]] = {}  # kind -> (since [ns], updates) above the bound
        self._last: dict[str, dict[str, float]] = {}
        self._bounds: dict[tuple[float, int], float] = {}
        self._t_first: int | None = None

    def info(self) -> dict[str, object]:
        """A summary line of the events (for :attr:`RunResult.info`), empty when there were none."""
        if not self.events:
            return {}
        kinds: dict[str, int] = {}
        for _, what in self.events:
            key = what.split(" (")[0]
            kinds[key] = kinds.get(key, 0) + 1
        first = (self.events[0][0] - (self._t_first or 0)) * 1e-9
        return {"numerical health": ", ".join(f"{n} x {k}" for k, n in kinds.items()) +
                f" (the first {first:.2f} s after the first message)"}

    def _bound(self, dof: int) -> float:
        key = (self.config.probability, dof)
        b = self._bounds.get(key)
        if b is None:
            b = self._bounds[key] = float(chi2.ppf(self.config.probability, dof))
        return b

    def innovation(self, y: Array, S: Array) -> None:
        """Called by the tracker at the prior, before gating, with the innovations ``y`` of every
        reading of the message and their covariance ``S = H P H^T + R`` (the stacked update's own
        arrays, not copied: the tracker does not change them in place).

        Only kept: the NIS of all readings is computed in :meth:`after` when the gate rejected
        some (otherwise it is the update's own NIS)."""
        self._pending = (y, S) if len(y) else None

    def _prior_nis(self, est: _Estimate) -> tuple[float, int] | None:
        """``(d^2, dof)`` of all the message's readings at the prior (module docstring)."""
        pending, self._pending = self._pending, None
        if pending is None:
            return None
        if not est.rejected and est.nis is not None:
            return est.nis, est.nis_dof
        y, S = pending
        try:
            d2 = float(y @ np.linalg.solve(S, y))
        except np.linalg.LinAlgError:
            d2 = np.inf
        return (d2 if np.isfinite(d2) else np.inf), len(y)

    def after(self, measurement: Measurement, est: E) -> E:
        """Called by :meth:`Tracker.fuse` after each message; returns the (possibly new) estimate."""
        tr = self.tracker
        if self._t_first is None:
            self._t_first = est.t_ns
        if not est.refused:
            self._last[measurement.kind] = measurement.readings
        pending = self._prior_nis(est)
        x, P = tr.ekf.x, tr.ekf.P
        if not math.isfinite(float(x @ x)):
            return self._reinitialise(est, "non-finite state")
        if not is_spd(P):
            fixed = repaired_covariance(P, self.config.eigen_floor_rel, self.config.eigen_floor_abs)
            if fixed is None:
                return self._reinitialise(est, "non-finite covariance")
            tr.ekf.P = fixed
            tr.counts["covariance_repairs"] = tr.counts.get("covariance_repairs", 0) + 1
            self.events.append((est.t_ns, "covariance repaired"))
            est.cov = np.array(fixed, dtype=float)
        if pending is None:
            return est
        d2, dof = pending
        kind = measurement.kind
        if d2 <= self._bound(dof):
            self._above.pop(kind, None)
            return est
        since, count = self._above.get(kind, (est.t_ns, 0))
        self._above[kind] = (since, count + 1)
        adaptive = getattr(tr, "adaptive", None)  # adaptive process noise answers a sustained excess itself:
        need = self.config.min_updates + (int(adaptive.window) if adaptive is not None else 0)  # its window first
        if (est.t_ns - since) * 1e-9 >= self.config.window_s and count + 1 >= need:
            tr.counts["diverged"] = tr.counts.get("diverged", 0) + 1
            why = (f"the NIS of every {kind} message above its {100 * self.config.probability:g}% bound for "
                   f"{(est.t_ns - since) * 1e-9:.2f} s")
            if self.config.reinitialise:
                return self._reinitialise(est, why)
            self.events.append((est.t_ns, f"diverged ({why})"))
            self._above.clear()
        return est

    def _reinitialise(self, est: E, why: str) -> E:
        tr = self.tracker
        layout = tr.layout
        x0, P0 = layout.prior()
        readings: Mapping[str, float] = {**self._last.get("joints", {}), **self._last.get("strings", {})}
        faults = getattr(tr, "faults", None)  # only the healthy sensors (estimation.faults)
        if faults is not None:
            isolated = faults.isolated
            readings = {k: v for k, v in readings.items() if k not in isolated}
            faults.restart_innovations()
        try:
            sol = solve_shape(tr.robot, readings, prior=True)
            if np.all(np.isfinite(sol.mean)) and np.all(np.isfinite(sol.cov)):
                x0[: layout.n_q] = sol.mean  # the strains restart from their prior
                P0[: layout.n_q, : layout.n_q] = sol.cov
        except (np.linalg.LinAlgError, ValueError):
            pass  # the prior itself
        t = tr.t_ns
        tr.reset(x0, P0)
        tr.t_ns = t
        tr.counts["reinitialised"] = tr.counts.get("reinitialised", 0) + 1
        self.events.append((est.t_ns, f"re-initialised from the static solve ({why})"))
        self._above.clear()
        est.cov = np.array(tr.ekf.P, dtype=float)
        est.mean = np.array(tr.ekf.x, dtype=float)
        return est


def nis_advice(mean_per_dof: float, band_lo: float, band_hi: float) -> str | None:
    """What a mean NIS per degree of freedom outside its 95% chi-square band ``[band_lo, band_hi]``
    means and what to do (None inside the band).

    For a consistent filter the NIS ``y^T S^-1 y`` of an update with ``m`` readings is chi-square
    with ``m`` dof, so its mean per dof is 1.  Below the band the innovations are smaller than
    the covariance ``S`` the description's noise gives: the sigmas are set too large (the
    estimates are right but their covariances too wide).  Above it they are larger: the sigmas
    are set too small or the model misses something (the covariances are too narrow).  Either
    way the fix is to fit the noise to the data with ``iscr-fusion tune``.
    """
    if band_lo <= mean_per_dof <= band_hi:
        return None
    if mean_per_dof < band_lo:
        what = "innovations smaller than the stated noise: its sigmas are too large, the covariances too wide"
    else:
        what = "innovations larger than the stated noise: its sigmas are too small (or the model misses a " \
               "load), the covariances too narrow"
    return f"{what}; fit them with 'iscr-fusion tune BAG --robot ROBOT.yaml --out TUNED.yaml' (or --tune)"
