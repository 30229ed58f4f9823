"""Sensor fault detection and isolation: each string, tendon and encoder watched by name.

:class:`SensorFaultMonitor` keeps, per sensor ``i`` (every name of the
:class:`~iscr_fusion.estimation.models.SensorSuite`), its last ``N`` (:attr:`FaultConfig.window`)
readings ``z_k`` and, where an estimator predicts it, its last ``N`` normalised innovations at the
prior, ``nu_i = y_i / sqrt(S_ii)`` of the message's innovations ``y = z - h(x^-)`` with covariance
``S = H P^- H^T + R`` (before the gate, so a rejected reading still counts; ``N(0, 1)`` for a
healthy sensor of a consistent filter).  Three tests run on a full window; ``alpha``
(:attr:`FaultConfig.false_alarm`, 1e-6) is each test's false-alarm probability per window on a
healthy sensor:

* *stuck* (the reading no longer moves with the robot nor with its noise): with the window's
  ``M = N/2`` disjoint consecutive pairs, ``D = sum_j (z_{2j+1} - z_{2j})^2 / (2 sigma_i^2)``.  For a
  healthy sensor, white noise of std ``sigma_i`` alone makes ``D ~ chi2(M)`` (the pairs do not
  overlap, so their differences are independent); the robot's motion only adds a non-centrality,
  which makes ``D`` larger.  Stuck when ``D < chi2.ppf(alpha, M)``, or when the same statistic over
  the window's last 4 readings (2 pairs) is below ``chi2.ppf(alpha, 2) = -2 ln(1 - alpha)`` (2e-6:
  a reading that repeats itself exactly is found after 4 readings, before its growing error has
  fooled the gate into rejecting the sensors that move).  A sensor is isolated as stuck only
  while fewer than half the sensors of its message kind (the strings topic; the joints topic) are
  stuck too: a whole message frozen is a transport fault, which the divergence check of
  :mod:`~iscr_fusion.estimation.health` answers (the others do not move either).
* *at its bound*: a finite reading with ``|z| >= b_i``, the geometric bound of
  :attr:`~iscr_fusion.estimation.models.SensorSuite.bound` (a string or tendon cannot change by its
  whole straight length; readings beyond it are dropped by every estimator already, readings *at*
  it are not).  Isolated after :attr:`FaultConfig.bound_readings` (3) consecutive such readings: a
  single glitch is the gate's job.
* *innovations* (a jump, a drift, a bias, or a stuck value while the robot moves):
  ``T = sum_k min(nu_k^2, c^2)`` over the window, ``c = 3`` (:attr:`FaultConfig.clip`).  For a
  consistent filter the innovations are white, ``sum_k nu_k^2 ~ chi2(N)``, and the clipped ``T`` is
  smaller, so the bound below keeps its false-alarm probability ``<= alpha``; the clip makes one
  glitch (an outlier, which the gate rejects) add at most ``c^2 = 9``: it takes about six readings
  beyond ``3 sigma`` in one window, a persistent fault, to fail the test.  Model error (a Cosserat
  rod against the modal model, a tip load) inflates every sensor of a group alike, so the bound
  is scaled by the group's common inflation,
  ``lambda_g = max(1, median_{j in g} T_j / N)`` (the group: one model, e.g. a segment's strings; the
  median of the group is not moved by one faulty member).  Inconsistent when
  ``T > lambda_g chi2.ppf(1 - alpha, N)``.  At most one sensor of a group is isolated by this test
  per message (the largest ``T / bound``), and never more than half of a group: a fault pulls the
  state and with it its neighbours' innovations, the isolation of the worst one removes that pull.
  Strings and tendons only: an encoder is the one sensor of its joint, so an offset in it cannot be
  told from the joint's motion (a lagging motion model makes its innovations large with no fault);
  the stuck and bound tests watch encoders too.

An isolated sensor is excluded by name from the update (its rows left out before the gate); its
innovations are still computed (against the state the others give), so that it can be
re-admitted.  *Hysteresis*: a sensor is re-admitted when every test has passed, at the stricter
re-admission level ``beta`` (:attr:`FaultConfig.readmit_level`, 1%: ``D >= chi2.ppf(beta, M)``,
``T <= lambda_g chi2.ppf(1 - beta, N)``, no reading at its bound in the window), for
:attr:`FaultConfig.readmit_readings` consecutive readings (default ``N``): the window that saw the
fault has passed and a whole clean one after it.

Readings, not seconds, make the window (its time span is ``N`` readings at the sensor's rate).  A
reading that repeats exactly is isolated after 4 readings, one at its bound after 3, a stuck value
with some jitter within a window, an inconsistent sensor once about six readings of a window are
beyond ``3 sigma``; re-admission takes at least two windows.  Limits: a sensor quantised more
coarsely than its ``sigma`` and at rest reads a constant, which the stuck test takes for a fault
(describe its ``sigma`` as at least its resolution); a slow drift is found once its innovations
exceed the group's by the bound above, not before.  A segment's 4 strings barely outnumber its
coefficients: a jump or drift of *one string* is largely explained by a wrong shape, and its
innovations spread over its neighbours (a large jump of one string can isolate its neighbour
instead, and a drift is found late); a tendon's jump or drift, which the strings contradict, is
isolated quickly (the delays measured: ``tests/estimation/test_faults.py``, run with ``-s``).
The stuck and bound tests need no estimate and name the sensor whatever the redundancy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from .._typing import Array, IntArray
from .models import EncoderModel, SensorSuite
from .types import Measurement

STUCK = "stuck"
BOUND = "at its geometric bound"
INNOVATIONS = "inconsistent innovations"
REASONS = (STUCK, BOUND, INNOVATIONS)
"""Why a sensor is isolated (as the summary and ``/diagnostics`` name it)."""


@dataclass(frozen=True)
class FaultConfig:
    """Settings of :class:`SensorFaultMonitor` (see the module docstring).

    enabled : watch and isolate (False: every reading is used, as before issue 23).
    window : readings per sensor in a window ``N`` (even, >= 4).
    false_alarm : ``alpha``, each test's false-alarm probability per window.
    readmit_level : ``beta``, the re-admission level of every test (hysteresis; > ``alpha``).
    readmit_readings : consecutive passing readings before re-admission (0: ``window``).
    bound_readings : consecutive readings at or beyond the bound that isolate.
    clip : ``c``, each ``|nu_k|`` is clipped at ``c`` in the innovation test (one glitch adds at most ``c^2``).
    """

    enabled: bool = True
    window: int = 20
    false_alarm: float = 1e-6
    readmit_level: float = 0.01
    readmit_readings: int = 0
    bound_readings: int = 3
    clip: float = 3.0

    def __post_init__(self) -> None:
        if int(self.window) != self.window or self.window < 4 or self.window % 2:
            raise ValueError(f"window must be an even whole number >= 4, not {self.window!r}")
        if not 0.0 < self.false_alarm < self.readmit_level < 0.5:
            raise ValueError("need 0 < false_alarm < readmit_level < 0.5, not "
                             f"{self.false_alarm!r}, {self.readmit_level!r}")
        if self.readmit_readings < 0 or self.bound_readings < 1:
            raise ValueError("readmit_readings must be >= 0 and bound_readings >= 1")


@dataclass
class Isolation:
    """One period a sensor was left out: ``name``, ``reason``, from ``start_ns`` to ``end_ns``
    (None while it lasts)."""

    name: str
    reason: str
    start_ns: int
    end_ns: int | None = None

    def covers(self, t_ns: int) -> bool:
        """Whether the sensor was isolated at ``t_ns``."""
        return self.start_ns <= t_ns and (self.end_ns is None or t_ns < self.end_ns)


@dataclass
class SensorFaultMonitor:
    """Per-sensor windows, tests and isolations (see the module docstring)."""

    suite: SensorSuite
    config: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        c = self.config
        self.names: list[str] = self.suite.names
        self._index = {n: i for i, n in enumerate(self.names)}
        m = len(self.names)
        models = self.suite.models
        self._sigma = np.concatenate([np.asarray(md.sigma, dtype=float) for md in models]) if m else np.zeros(0)
        self._bound = np.array([self.suite.bound[n] for n in self.names], dtype=float)
        self._group = np.concatenate([np.full(len(md.names), g) for g, md in enumerate(models)]).astype(int) \
            if m else np.zeros(0, dtype=int)
        self._group_size = np.bincount(self._group, minlength=len(models)) if m else np.zeros(0, dtype=int)
        self._path = np.array([not isinstance(self.suite.owner[n], EncoderModel) for n in self.names], dtype=bool)
        self._joints_kind = np.array([isinstance(self.suite.owner[n], EncoderModel) or
                                      self.suite.owner[n].kind == "tendons" for n in self.names], dtype=bool)
        N = int(c.window)
        M = N // 2
        self._N, self._M = N, M
        self._z_last = np.zeros(m)
        self._z_n = np.zeros(m, dtype=np.int64)  # readings seen
        self._pairs = np.zeros((M, m))  # d^2 / (2 sigma^2) of the last M pairs (readings 2j, 2j + 1)
        self._D = np.zeros(m)  # their sum
        self._D2 = np.zeros(m)  # the sum of the last 2
        self._last_pair = np.zeros(m)
        self._nu = np.zeros((N, m))  # the last N clipped nu^2
        self._nu_n = np.zeros(m, dtype=np.int64)
        self._T = np.zeros(m)  # their sum
        self._at_bound = np.zeros(m, dtype=np.int64)  # consecutive readings at or beyond the bound
        self._bound_seen = np.full(m, -1, dtype=np.int64)  # reading count of the last one at the bound
        self._passing = np.zeros(m, dtype=np.int64)  # consecutive readings passing re-admission
        self._isolated = np.zeros(m, dtype=bool)
        self._reason: dict[str, str] = {}
        self.isolations: list[Isolation] = []
        self.left_out = 0
        """Readings left out of updates because their sensor was isolated."""
        a, b = c.false_alarm, c.readmit_level
        self._stuck_lo, self._stuck_ok = float(chi2.ppf(a, M)), float(chi2.ppf(b, M))
        self._stuck_short = float(chi2.ppf(a, 2))
        self._innov_hi, self._innov_ok = float(chi2.ppf(1 - a, N)), float(chi2.ppf(1 - b, N))
        self._readmit = int(c.readmit_readings) or N
        self._clip = float(c.clip) ** 2
        self._plans: dict[tuple[str, ...], tuple[IntArray, IntArray]] = {}
        self._t_first: int | None = None

    # ------------------------------------------------------------------ state
    @property
    def isolated(self) -> dict[str, str]:
        """Isolated sensors now: name -> reason."""
        return dict(self._reason)

    def restart_innovations(self) -> None:
        """Forget the innovation windows (the filter was re-initialised: its old innovations say
        nothing of the sensors now); reading windows, bound counts and isolations are kept."""
        self._nu_n[:] = 0
        self._T[:] = 0.0
        self._nu[:] = 0.0

    def _plan(self, names: tuple[str, ...]) -> tuple[IntArray, IntArray]:
        """Positions in the message of its known names, and their sensor indices (cached)."""
        p = self._plans.get(names)
        if p is None:
            if len(self._plans) > 256:
                self._plans.clear()
            pos = [k for k, n in enumerate(names) if n in self._index]
            p = self._plans[names] = (np.array(pos, dtype=int), np.array([self._index[names[k]] for k in pos],
                                                                          dtype=int))
        return p

    # ------------------------------------------------------------------ feeding
    def observe(self, t_ns: int, readings: Mapping[str, float], names: Sequence[str] = (),
                nu: Array | None = None, values: Array | None = None) -> frozenset[str]:
        """One message: its raw ``readings`` (every known name; non-finite values ignored) and, for
        the evaluated ``names``, their normalised innovations ``nu`` (:func:`normalised_innovations`);
        ``values``: the readings of ``names`` when those are all of the message's (finite, known:
        then the raw readings are not read again).  Updates the windows, runs the tests of the
        sensors it touched and returns the names of this message that are isolated (to be left out
        of the update)."""
        if not self.config.enabled or not readings:
            return frozenset()
        if self._t_first is None:
            self._t_first = int(t_ns)
        if values is not None and names:
            _, idx = self._plan(tuple(names))
            vals = np.asarray(values, dtype=float)
            iv = idx
        else:
            pos, idx = self._plan(tuple(readings))
            if not len(idx):
                return frozenset()
            try:
                vals = np.fromiter(readings.values(), dtype=float, count=len(readings))[pos]
            except (TypeError, ValueError):
                vals = np.array([_as_float(v) for v in readings.values()])[pos]
            ok = np.isfinite(vals)
            if not ok.all():
                idx, vals = idx[ok], vals[ok]
                if not len(idx):
                    return frozenset()
            iv = self._plan(tuple(names))[1] if names else idx
        M, N = self._M, self._N
        n = self._z_n[idx]
        absv = np.abs(vals)
        closing = (n % 2) == 1  # the reading that completes a pair
        if closing.any():
            ic = idx[closing]
            if absv.max() < 1e150:
                d2 = (vals[closing] - self._z_last[ic]) ** 2 / (2.0 * self._sigma[ic] ** 2)
            else:
                with np.errstate(over="ignore", invalid="ignore"):  # hostile readings (1e300): D = inf
                    d2 = (vals[closing] - self._z_last[ic]) ** 2 / (2.0 * self._sigma[ic] ** 2)
                d2 = np.where(np.isfinite(d2), d2, np.inf)
            slot = (n[closing] // 2) % M
            old = self._pairs[slot, ic]
            fine = np.isfinite(old) & np.isfinite(d2)
            self._D[ic] = np.where(fine, self._D[ic] + d2 - np.where(fine, old, 0.0), np.inf)
            self._pairs[slot, ic] = d2
            self._D2[ic] = d2 + self._last_pair[ic]
            self._last_pair[ic] = d2
            wrap = slot == M - 1  # re-sum exactly once per window (no drift of the running sum)
            if wrap.any():
                self._D[ic[wrap]] = self._pairs[:, ic[wrap]].sum(axis=0)
        self._z_last[idx] = vals
        self._z_n[idx] = n + 1
        at = absv >= self._bound[idx]
        self._at_bound[idx] = np.where(at, self._at_bound[idx] + 1, 0)
        if at.any():
            self._bound_seen[idx[at]] = self._z_n[idx[at]]
        if names and nu is not None and len(nu):
            nu2 = np.minimum(np.asarray(nu, dtype=float) ** 2, self._clip)
            good = np.isfinite(nu2)
            if not good.all():
                iv, nu2 = iv[good], nu2[good]
            slot = self._nu_n[iv] % N
            self._T[iv] += nu2 - self._nu[slot, iv]
            self._nu[slot, iv] = nu2
            self._nu_n[iv] += 1
            wrap = slot == N - 1
            if wrap.any():
                self._T[iv[wrap]] = self._nu[:, iv[wrap]].sum(axis=0)
        self._decide(int(t_ns), idx, closing)
        iso = self._isolated[idx]
        if not iso.any():
            return frozenset()
        out = frozenset(self.names[i] for i in idx[iso].tolist())
        self.left_out += len(out)
        return out

    # ------------------------------------------------------------------ tests
    def _lambda(self, groups: IntArray) -> Array:
        """``lambda_g`` (the module docstring) of each of ``groups``."""
        full = self._nu_n >= self._N
        per = self._T / self._N
        lam = {}
        for g in np.unique(groups).tolist():
            members = per[(self._group == g) & full]
            lam[g] = max(1.0, float(np.median(members))) if len(members) >= 3 else 1.0
        return np.array([lam[g] for g in groups.tolist()])

    def _decide(self, t_ns: int, idx: IntArray, closing: NDArray[np.bool_]) -> None:
        """Run the tests of the sensors ``idx`` (``closing``: their reading completed a pair) and
        isolate or re-admit them."""
        M, N = self._M, self._N
        pairs = self._z_n[idx] // 2
        T = self._T[idx]
        at_bound = self._at_bound[idx] >= self.config.bound_readings
        D = np.where(pairs >= M, self._D[idx], np.nan)
        stuck = closing & ((D < self._stuck_lo) | ((self._D2[idx] < self._stuck_short) & (pairs >= 2)))
        if not (stuck.any() or at_bound.any() or (T > self._innov_hi).any() or self._isolated[idx].any()):
            return  # the usual case: every test passes and nothing is isolated
        if stuck.any():  # "while others move": fewer than half of the sensors of its message kind stuck
            kind = self._joints_kind[idx]
            for joints in (False, True):
                sel = kind == joints
                if sel.any() and 2 * int(np.count_nonzero(stuck[sel])) >= int(np.count_nonzero(sel)):
                    stuck[sel] = False
        full = self._nu_n[idx] >= N
        inconsistent = full & (T > self._innov_hi) & self._path[idx]  # lambda >= 1: a first screen
        ratio = np.zeros(len(idx))
        if inconsistent.any():
            k = np.flatnonzero(inconsistent)
            ratio[k] = T[k] / (self._lambda(self._group[idx[k]]) * self._innov_hi)
            inconsistent &= ratio > 1.0
            for g in np.unique(self._group[idx[inconsistent]]).tolist():  # one per group, at most half of it
                cand = np.flatnonzero(inconsistent & (self._group[idx] == g))
                already = int(np.count_nonzero(self._isolated & (self._group == g)))
                worst = cand[int(np.argmax(ratio[cand]))]
                inconsistent[cand] = False
                if not self._isolated[idx[worst]] and 2 * (already + 1) <= self._group_size[g]:
                    inconsistent[worst] = True
        fault = stuck | at_bound | inconsistent
        if fault.any():
            for j in np.flatnonzero(fault & ~self._isolated[idx]).tolist():
                self._isolate(int(idx[j]), STUCK if stuck[j] else BOUND if at_bound[j] else INNOVATIONS, t_ns)
        iso = np.flatnonzero(self._isolated[idx])
        if not len(iso):
            return
        ii = idx[iso]
        clean = ~(D[iso] < self._stuck_ok) & (self._z_n[ii] >= N)  # NaN passes
        ok_T = np.where(full[iso], T[iso] / (self._lambda(self._group[ii]) * self._innov_ok), 0.0)
        clean &= ~(ok_T > 1.0)
        clean &= (self._bound_seen[ii] < 0) | (self._z_n[ii] - self._bound_seen[ii] >= N)
        self._passing[ii] = np.where(clean, self._passing[ii] + 1, 0)
        for i in ii[self._passing[ii] >= self._readmit].tolist():
            self._readmit_sensor(i, t_ns)

    def _isolate(self, i: int, reason: str, t_ns: int) -> None:
        name = self.names[i]
        self._isolated[i] = True
        self._passing[i] = 0
        self._reason[name] = reason
        self.isolations.append(Isolation(name, reason, t_ns))

    def _readmit_sensor(self, i: int, t_ns: int) -> None:
        name = self.names[i]
        self._isolated[i] = False
        self._passing[i] = 0
        self._reason.pop(name, None)
        self._nu_n[i] = 0  # its innovations while isolated were against the others' state
        self._T[i] = 0.0
        self._nu[:, i] = 0.0
        for iso in reversed(self.isolations):
            if iso.name == name and iso.end_ns is None:
                iso.end_ns = t_ns
                break

    # ------------------------------------------------------------------ reporting
    def info(self) -> dict[str, object]:
        """The summary line (for :attr:`RunResult.info`), empty when no sensor was isolated."""
        if not self.isolations:
            return {}
        t0 = self._t_first or 0
        parts = []
        for iso in self.isolations:
            end = "to the end" if iso.end_ns is None else f"re-admitted at {(iso.end_ns - t0) * 1e-9:.2f} s"
            parts.append(f"{iso.name} ({iso.reason}, from {(iso.start_ns - t0) * 1e-9:.2f} s, {end})")
        return {"isolated sensors": "; ".join(parts)}

    def intervals(self) -> list[Isolation]:
        """Every isolation period (copies), in the order they began."""
        return [Isolation(i.name, i.reason, i.start_ns, i.end_ns) for i in self.isolations]


def normalised_innovations(y: Array, S: Array) -> Array:
    """``nu_i = y_i / sqrt(S_ii)`` of innovations ``y`` with covariance ``S`` (the module docstring);
    NaN where ``S_ii`` is not positive."""
    d = np.diagonal(S)
    if (d > 0).all():  # the usual case (NaN fails)
        out: Array = y / np.sqrt(d)
        return out
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, y / np.sqrt(np.where(d > 0, d, 1.0)), np.nan)


def _as_float(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]  # any object: what float() refuses is caught below
    except (TypeError, ValueError):
        return math.nan


def masked(measurements: Sequence[Measurement], periods: Sequence[Isolation]) -> list[Measurement]:
    """``measurements`` without the readings of the sensors isolated at their stamps in ``periods``
    (the smoother's mask: the factors of a faulty sensor left out over its isolated periods)."""
    out = []
    for m in measurements:
        drop = {p.name for p in periods if p.covers(m.t_ns) and p.name in m.readings}
        out.append(Measurement(m.t_ns, m.kind, {k: v for k, v in m.readings.items() if k not in drop}) if drop else m)
    return out
