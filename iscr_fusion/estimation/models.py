"""Measurement and process models over the estimation state, shared by the EKF and the smoother.

Estimation state
----------------
``x = [q, qdot, b, eps]``: ``q`` the robot's kinematic state (revolute angles [rad], modal
coefficients [1/m], in chain order; ``datasets/README.md`` section 2), ``qdot`` its rates (only with the
constant-velocity motion model), ``b`` one reading bias [m] per actuation tendon that has
``bias_sigma`` (only when tendon biases are enabled) and ``eps`` the mean axial strain (-) of each
segment that has ``axial_strain_sigma``.

Measurement models
------------------
* strings of a segment:  ``z = l(c) - l(0) + eps l(0) + v``, ``v ~ N(0, diag(sigma^2))``
* tendons of a segment:  ``z = l(c) - l(0) + eps l(0) + b + v`` (``b``, ``eps`` only when in the state)
* revolute encoders:     ``z = theta + v``

The strain term is the first-order effect of stretching the rod uniformly by ``1 + eps`` on a
path of straight length ``l(0)`` (its product with the curvature terms, ``eps (l(c) - l(0))``, is
of order ``eps r kappa`` and left out).  A tendon-actuated rod shortens under its tendons' tension
by ``eps = -T / EA`` (3e-4 on the default robot): the same offset on every path of the segment,
which an inextensible model can only explain by a wrong shape (1.1 mm at the default robot's tip;
``datasets/README.md`` section 2).

Each model evaluates ``h(x)`` and ``H(x) = dh/dx`` (over the full estimation state) for any
subset of its sensors, given by name.

Process models
--------------
* random walk: ``q_{k+1} = q_k + w``, ``Q = diag(process_sigma^2) dt``; bias: ``bias_sigma^2 dt``;
  strain (with either motion model): ``axial_strain_process_sigma^2 dt``.
* constant velocity: ``[q; qdot]_{k+1} = [[I, dt I], [0, I]] [q; qdot]_k + w`` with the
  continuous white-acceleration noise of intensity ``process_sigma^2``:
  ``Q = s^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (``process_sigma`` then in units/s^(3/2)).

Prior: mean zero, ``prior_sigma`` on ``q``; ``prior_sigma`` per second on ``qdot``;
``10 bias_sigma`` (m) on each bias; ``axial_strain_sigma`` on each strain.

Mechanics prior (a description's ``prior:`` section, ``docs/prior.md``): the segments' coefficients
``c`` take the zero-mean prior ``N(0, S)`` with the learnt second moment ``S`` (full, across
segments), and under the random walk they follow the Ornstein–Uhlenbeck process
``dc = A c dt + dW``, ``Cov(dW) = Q_c dt`` (``Q_c = diag(process_sigma^2)``), with the drift
``A = -Q_c S^-1 / 2``, whose stationary covariance is ``S`` (``A S + S A^T + Q_c = 0``).  In the
whitened coordinates ``y = V^T L^-1 c`` (``S = L L^T``, ``L^-1 Q_c L^-T = V diag(w) V^T``) it
decouples: ``F = L V diag(exp(-w dt / 2)) V^T L^-1`` and ``Q = L V diag(1 - exp(-w dt)) V^T L^T``
(exact for any ``dt``; as ``S`` grows it tends to the random walk).  Directions the readings do
not see thus keep the variance the mechanics gives them.  The constant-velocity model keeps its
process (the prior then sets only the initial covariance).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .._typing import Array, IntArray
from ..conventions import MOTIONS
from ..kinematics.robot import Robot
from ..kinematics.routing import path_readings
from ..kinematics.segment import Segment

BIAS_PRIOR_FACTOR = 10.0
"""The prior std of a tendon bias is this many ``bias_sigma`` [m]."""
ENCODER_BOUND_RAD = 2000.0 * math.pi
"""Largest plausible revolute reading [rad] (1000 turns); string and tendon readings are bounded by
their path length (:attr:`SensorSuite.bound`)."""


@dataclass
class StateLayout:
    """Where everything sits in the estimation state ``x = [q, qdot, b, eps]``.

    ``axial_strain`` : carry the strain ``eps`` of the segments that describe it (``axial_strain_sigma``);
    False gives the kinematic layout ``[q, qdot, b]`` (observability and design studies).
    """

    robot: Robot
    motion: str = "random_walk"
    tendon_bias: bool = False
    axial_strain: bool = True

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, not {self.motion!r}")
        n = self.robot.state_size
        self.n_q = n
        self.rate_slice = slice(n, 2 * n) if self.motion == "constant_velocity" else slice(n, n)
        self.bias_index: dict[str, int] = {}
        self._bias_sigmas: dict[str, float] = {}
        i = self.rate_slice.stop
        if self.tendon_bias:
            for seg in self.robot.segments:
                for p in seg.tendons.paths:
                    if p.bias_sigma is not None:
                        self.bias_index[p.name] = i
                        self._bias_sigmas[p.name] = float(p.bias_sigma)
                        i += 1
        self.strain_index: dict[str, int] = {}
        if self.axial_strain:
            for seg in self.robot.segments:
                if seg.axial_strain_sigma is not None:
                    self.strain_index[seg.name] = i
                    i += 1
        self.size = i
        self.names = list(self.robot.state_names)
        if self.motion == "constant_velocity":
            self.names += [f"{nm}/rate" for nm in self.robot.state_names]
        self.names += [f"{nm}/bias" for nm in self.bias_index]
        self.names += [f"{nm}/strain" for nm in self.strain_index]
        self._ou = self._reversion()

    def _reversion(self) -> tuple[IntArray, Array, Array, Array] | None:
        """The mean-reverting process of a mechanics prior (module docstring): the prior's columns,
        ``L V`` and ``V^T L^-1`` (``S = L L^T``, ``L^-1 Q_c L^-T = V diag(w) V^T``) and ``w``."""
        sp = self.robot.shape_prior
        if sp is None or self.motion != "random_walk":
            return None
        cols = sp.cols
        Lc = np.linalg.cholesky(sp.second_moment)
        Li = np.linalg.inv(Lc)
        Qc = np.diag(self.robot.process_sigma[cols] ** 2)
        w, V = np.linalg.eigh(Li @ Qc @ Li.T)
        return cols, Lc @ V, V.T @ Li, np.clip(w, 0.0, None)

    def full(self, x: Array) -> Array:
        """An estimation state from ``x`` (..., size) or (..., n_q): ``x`` itself, or a robot state ``q``
        padded with zero rates, biases and strains; ``ValueError`` for any other size."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] == (self.size,):
            return x
        if x.shape[-1:] != (self.n_q,):
            raise ValueError(f"a state of {x.shape[-1] if x.ndim else 'no'} values: this layout's estimation "
                             f"state has {self.size} and its robot state {self.n_q}")
        out = np.zeros(x.shape[:-1] + (self.size,))
        out[..., : self.n_q] = x
        return out

    def q(self, x: Array) -> Array:
        """The kinematic part ``q`` of an estimation state."""
        out: Array = np.asarray(x)[: self.n_q]
        return out

    def prior(self) -> tuple[Array, Array]:
        """Prior mean (zeros) and covariance (diagonal) of the estimation state."""
        sig = [self.robot.prior_sigma]
        if self.motion == "constant_velocity":
            sig.append(self.robot.prior_sigma)
        if self.bias_index:
            sig.append(np.array([BIAS_PRIOR_FACTOR * self._bias_sigma(nm) for nm in self.bias_index]))
        if self.strain_index:
            sig.append(np.array([self.robot.segment(nm).axial_strain_sigma for nm in self.strain_index], dtype=float))
        s = np.concatenate(sig)
        P = np.diag(s**2)
        sp = self.robot.shape_prior
        if sp is not None:  # the learnt prior over the coefficients (and their rates' scale)
            P[np.ix_(sp.cols, sp.cols)] = sp.second_moment
        return np.zeros(self.size), P

    def _bias_sigma(self, tendon: str) -> float:
        return self._bias_sigmas[tendon]

    def process(self, dt: float) -> tuple[Array, Array]:
        """Transition matrix ``F`` and process covariance ``Q`` over ``dt`` seconds."""
        dt = max(float(dt), 0.0)
        n = self.n_q
        F = np.eye(self.size)
        Q = np.zeros((self.size, self.size))
        s2 = self.robot.process_sigma**2
        if self.motion == "random_walk":
            Q[:n, :n] = np.diag(s2 * dt)
            if self._ou is not None:  # mean-reverting towards the prior's zero mean, stationary covariance S
                cols, LV, VtLi, w = self._ou
                f = np.exp(-0.5 * w * dt)
                q = -np.expm1(-w * dt)
                ix = np.ix_(cols, cols)
                F[ix] = (LV * f[None, :]) @ VtLi
                Qs = (LV * q[None, :]) @ LV.T
                Q[ix] = 0.5 * (Qs + Qs.T)
        else:
            r = self.rate_slice
            F[:n, r] = dt * np.eye(n)
            Q[:n, :n] = np.diag(s2 * dt**3 / 3.0)
            Q[:n, r] = Q[r, :n] = np.diag(s2 * dt**2 / 2.0)
            Q[r, r] = np.diag(s2 * dt)
        for nm, i in self.bias_index.items():
            Q[i, i] = self._bias_sigma(nm) ** 2 * dt
        for nm, i in self.strain_index.items():
            Q[i, i] = self.robot.segment(nm).axial_strain_process_sigma ** 2 * dt
        return F, Q


@dataclass
class Evaluation:
    """A model evaluated for some sensors: names, prediction ``h`` (m,), ``H`` (m, n), noise ``sigma``."""

    names: list[str]
    h: Array
    H: Array
    sigma: Array

    @property
    def R(self) -> Array:
        """Measurement noise covariance ``diag(sigma^2)``."""
        return np.diag(self.sigma**2)


class _NamedSensors:
    """Name lookup shared by the measurement models (``names``, ``_lookup``)."""

    names: list[str]
    _lookup: dict[str, int]

    def indices(self, names: list[str] | None) -> IntArray:
        """Sensor indices for ``names`` (all when None); ``KeyError`` for unknown names."""
        if names is None:
            return np.arange(len(self.names))
        return np.array([self._lookup[n] for n in names], dtype=int)


class _PathModel(_NamedSensors):
    """Readings of one segment's strings or tendons (shared code)."""

    kind = ""

    def __init__(self, layout: StateLayout, segment: Segment, tendons: bool) -> None:
        self.layout = layout
        self.segment = segment
        self.paths = segment.tendons if tendons else segment.strings
        self.names = list(self.paths.names)
        self.sigma = self.paths.sigmas.copy()
        self.cols = layout.robot.slices[segment.name]
        self._lookup = {n: i for i, n in enumerate(self.names)}
        self.bias_cols = np.array([layout.bias_index.get(n, -1) for n in self.names], dtype=int)
        self._bias_rows = np.flatnonzero(self.bias_cols >= 0)
        self.strain_col = layout.strain_index.get(segment.name, -1)

    def evaluate(self, x: Array, names: list[str] | None = None) -> Evaluation:
        """``h(x)`` and ``H(x)`` for the sensors ``names`` (all when None)."""
        idx = self.indices(names)
        h, H = self.evaluate_all(x)
        return Evaluation([self.names[i] for i in idx], h[idx], H[idx], self.sigma[idx])

    def evaluate_all(self, x: Array) -> tuple[Array, Array]:
        """``h(x)`` (..., m) and ``H(x)`` (..., m, n) of every sensor, for a state (n,) or a batch of
        states (..., n) in the same numpy calls (the smoother linearises every state at once)."""
        x = np.asarray(x, dtype=float)
        z, Jc = self.paths.readings_and_jacobian(x[..., self.cols])
        H = np.zeros(x.shape[:-1] + (len(self.names), self.layout.size))
        H[..., self.cols] = Jc
        rows = self._bias_rows
        if len(rows):
            b = self.bias_cols[rows]
            z[..., rows] += x[..., b]
            H[..., rows, b] = 1.0
        if self.strain_col >= 0:
            l0 = self.paths.lengths0
            z += x[..., self.strain_col, None] * l0
            H[..., self.strain_col] = l0
        return z, H


class StringModel(_PathModel):
    """String-potentiometer readings of one segment (``datasets/README.md`` section 1)."""

    kind = "strings"

    def __init__(self, layout: StateLayout, segment: Segment) -> None:
        super().__init__(layout, segment, tendons=False)


class TendonModel(_PathModel):
    """Actuation-tendon readings of one segment, plus the tendon bias when it is in the state."""

    kind = "tendons"

    def __init__(self, layout: StateLayout, segment: Segment) -> None:
        super().__init__(layout, segment, tendons=True)


class EncoderModel(_NamedSensors):
    """Revolute-joint encoders: ``z = theta + v``, ``v ~ N(0, encoder_sigma^2)``."""

    kind = "encoders"

    def __init__(self, layout: StateLayout) -> None:
        self.layout = layout
        robot = layout.robot
        self.names = [j.name for j in robot.joints]
        self.sigma = np.array([j.encoder_sigma for j in robot.joints])
        self.cols = np.array([robot.slices[j.name].start for j in robot.joints], dtype=int)
        self._lookup = {n: i for i, n in enumerate(self.names)}

    def evaluate(self, x: Array, names: list[str] | None = None) -> Evaluation:
        """``h(x) = theta`` and the selection matrix ``H``."""
        idx = self.indices(names)
        H = np.zeros((len(idx), self.layout.size))
        H[np.arange(len(idx)), self.cols[idx]] = 1.0
        return Evaluation([self.names[i] for i in idx], np.asarray(x, dtype=float)[self.cols[idx]], H, self.sigma[idx])

    def evaluate_all(self, x: Array) -> tuple[Array, Array]:
        """``h(x)`` (..., m) and ``H`` (..., m, n) of every encoder, for a state or a batch of states."""
        x = np.asarray(x, dtype=float)
        H = np.zeros(x.shape[:-1] + (len(self.names), self.layout.size))
        H[..., np.arange(len(self.names)), self.cols] = 1.0
        return x[..., self.cols], H


Model = StringModel | TendonModel | EncoderModel


STACK_CACHE_SIZE = 256
"""Distinct sets of readings (by model and name) whose stacked arrays a suite keeps."""


class StackedSensors:
    """The sensors of several model groups stacked into one evaluation (one message's readings).

    Every string and tendon path of the groups goes through one call of
    :func:`~iscr_fusion.kinematics.routing.path_readings` with its quadrature arrays mapped into
    the columns of the estimation state (so the Jacobian rows come out as rows of ``H``), the
    encoders by index; rows are in group order, as stacking every model's :meth:`evaluate` gives
    (tested).  Built once per distinct set of names (:meth:`SensorSuite.stacked`).
    """

    def __init__(self, layout: StateLayout, groups: list[tuple[Model, list[str]]]) -> None:
        n = layout.size
        self.names = [nm for _, names in groups for nm in names]
        self.sizes = [len(names) for _, names in groups]
        self.sigma = np.concatenate([m.sigma[m.indices(names)] for m, names in groups]) if groups else np.zeros(0)
        path_rows: list[tuple[int, Array, Array, Array, float, int, int]] = []  # row, W0, G, w, l0, bias, strain
        enc_rows: list[tuple[int, int]] = []  # row, state column
        row = 0
        for m, names in groups:
            idx = m.indices(names)
            if isinstance(m, EncoderModel):
                enc_rows += [(row + i, int(m.cols[j])) for i, j in enumerate(idx)]
            else:
                for i, j in enumerate(idx):
                    W0, G, w = m.paths.quadrature(int(j))
                    Gs = np.zeros((len(w), 3, n))
                    Gs[..., m.cols] = G
                    path_rows.append((row + i, W0, Gs, w, float(m.paths.lengths0[j]), int(m.bias_cols[j]),
                                      m.strain_col))
            row += len(idx)
        self.m = row
        P = len(path_rows)
        self._W0 = np.concatenate([r[1] for r in path_rows]) if P else np.zeros((0, 3))
        self._G = np.ascontiguousarray(np.concatenate([r[2] for r in path_rows])) if P else np.zeros((0, 3, n))
        self._w = np.concatenate([r[3] for r in path_rows]) if P else np.zeros(0)
        self._starts = np.concatenate([[0], np.cumsum([len(r[3]) for r in path_rows])]).astype(np.int64)
        self._l0 = np.array([r[4] for r in path_rows])
        self._path_rows = np.array([r[0] for r in path_rows], dtype=int)
        bias = [(p, r[5]) for p, r in enumerate(path_rows) if r[5] >= 0]
        self._bias_paths = np.array([b[0] for b in bias], dtype=int)
        self._bias_cols = np.array([b[1] for b in bias], dtype=int)
        strain = [(p, r[6]) for p, r in enumerate(path_rows) if r[6] >= 0]
        self._strain_paths = np.array([e[0] for e in strain], dtype=int)
        self._strain_cols = np.array([e[1] for e in strain], dtype=int)
        self._strain_l0 = self._l0[self._strain_paths] if P else np.zeros(0)
        self._enc_rows = np.array([e[0] for e in enc_rows], dtype=int)
        self._enc_cols = np.array([e[1] for e in enc_rows], dtype=int)
        self._direct = P == self.m and bool(np.array_equal(self._path_rows, np.arange(P)))  # paths in row order
        self._n = n

    def evaluate(self, x: Array) -> tuple[Array, Array]:
        """``h(x)`` (m,) and ``H(x)`` (m, n) of the stacked sensors."""
        if len(self._path_rows):
            z, J = path_readings(self._W0, self._G, self._w, self._starts, self._l0, x)
            if len(self._bias_paths):
                z[self._bias_paths] += x[self._bias_cols]
                J[self._bias_paths, self._bias_cols] = 1.0
            if len(self._strain_paths):
                z[self._strain_paths] += x[self._strain_cols] * self._strain_l0
                J[self._strain_paths, self._strain_cols] = self._strain_l0
            if self._direct:
                return z, J
        h = np.empty(self.m)
        H = np.zeros((self.m, self._n))
        if len(self._path_rows):
            h[self._path_rows] = z
            H[self._path_rows] = J
        if len(self._enc_rows):
            h[self._enc_rows] = x[self._enc_cols]
            H[self._enc_rows, self._enc_cols] = 1.0
        return h, H


def as_reading(value: object) -> float:
    """A reading as a float; NaN for anything that is not a number (then skipped like NaN)."""
    try:
        return float(value)  # type: ignore[arg-type]  # any object: float() raising is the check
    except (TypeError, ValueError):
        return math.nan


class SplitReadings(NamedTuple):
    """Readings grouped by model: ``groups`` ``[(model, names, z)]`` in model order, the
    ``unknown`` names (not in the description) and the number ``skipped`` (NaN or inf)."""

    groups: list[tuple[Model, list[str], Array]]
    unknown: list[str]
    skipped: int


@dataclass
class SensorSuite:
    """Every measurement model of a robot, and the routing of named readings to them.

    Attributes
    ----------
    models : one :class:`StringModel` and one :class:`TendonModel` per segment (when it has
        such sensors), then one :class:`EncoderModel` (when there are joints).
    owner : sensor name -> the model that predicts it.
    bound : sensor name -> largest plausible ``|reading|``: a string or tendon cannot change by more
        than its straight path length ``l(0)`` [m] (``datasets/README.md`` section 3); an encoder
        :data:`ENCODER_BOUND_RAD`.
    """

    layout: StateLayout
    models: list[Model] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.models:
            for seg in self.layout.robot.segments:
                if len(seg.strings):
                    self.models.append(StringModel(self.layout, seg))
                if len(seg.tendons):
                    self.models.append(TendonModel(self.layout, seg))
            if self.layout.robot.joints:
                self.models.append(EncoderModel(self.layout))
        self.owner: dict[str, Model] = {n: m for m in self.models for n in m.names}
        self.bound: dict[str, float] = {n: float(b) for m in self.models for n, b in zip(
            m.names, m.paths.lengths0 if isinstance(m, _PathModel) else [ENCODER_BOUND_RAD] * len(m.names))}
        self._order = {id(m): i for i, m in enumerate(self.models)}
        self._stacks: dict[tuple[tuple[int, tuple[str, ...]], ...], StackedSensors] = {}
        self._plans: dict[tuple[str, ...], tuple[list[tuple[Model, list[str], IntArray]], list[str], Array]] = {}

    def stacked(self, groups: list[tuple[Model, list[str], Array]]) -> StackedSensors:
        """The :class:`StackedSensors` of ``split`` groups (cached per models and names)."""
        key = tuple((self._order[id(m)], tuple(names)) for m, names, _ in groups)
        st = self._stacks.get(key)
        if st is None:
            if len(self._stacks) >= STACK_CACHE_SIZE:
                self._stacks.clear()
            st = self._stacks[key] = StackedSensors(self.layout, [(m, names) for m, names, _ in groups])
        return st

    @property
    def names(self) -> list[str]:
        """All sensor names, in model order."""
        return [n for m in self.models for n in m.names]

    def split(self, readings: Mapping[str, float]) -> SplitReadings:
        """Group the plausible readings by model: the one place where, for every estimator, NaN/inf
        readings and readings beyond their geometric :attr:`bound` are dropped (both counted as
        ``skipped``); unknown names are counted, not grouped.

        A message's names repeat from message to message: their grouping is kept per name
        tuple, and a message whose readings are all finite is grouped with one array indexing
        per group, when every reading is finite and inside its bound (the loop below handles the others).
        """
        key = tuple(readings)
        plan = self._plans.get(key)
        if plan is None:
            if len(self._plans) >= STACK_CACHE_SIZE:
                self._plans.clear()
            plan = self._plans[key] = self._plan(key)
        groups, unknown, bounds = plan
        if not unknown:
            try:
                values = np.fromiter(readings.values(), dtype=float, count=len(key))
            except (TypeError, ValueError):
                values = None
            if values is not None and bool((np.abs(values) <= bounds).all()):  # False for NaN/inf
                return SplitReadings([(m, list(names), values[pos]) for m, names, pos in groups], [], 0)
        return self._split_each(readings)

    def _plan(self, names: tuple[str, ...]) -> tuple[list[tuple[Model, list[str], IntArray]], list[str], Array]:
        """The groups (model, names, positions in the message) of a tuple of names, the unknown
        ones and the bound of each name (in message order; infinite for unknown names)."""
        by: dict[int, tuple[Model, list[str], list[int]]] = {}
        unknown = []
        for i, name in enumerate(names):
            m = self.owner.get(name)
            if m is None:
                unknown.append(name)
                continue
            g = by.setdefault(id(m), (m, [], []))
            g[1].append(name)
            g[2].append(i)
        ordered = sorted(by.values(), key=lambda g: self._order[id(g[0])])
        bounds = np.array([self.bound.get(n, math.inf) for n in names], dtype=float)
        return [(m, nm, np.array(pos, dtype=int)) for m, nm, pos in ordered], unknown, bounds

    def _split_each(self, readings: Mapping[str, float]) -> SplitReadings:
        """:meth:`split`, reading by reading."""
        groups: dict[int, tuple[Model, list[str], list[float]]] = {}
        unknown = []
        skipped = 0
        for name, value in readings.items():
            m = self.owner.get(name)
            if m is None:
                unknown.append(name)
                continue
            try:
                v = float(value)
            except (TypeError, ValueError):  # not a number: skipped like NaN
                v = math.nan
            if not abs(v) <= self.bound[name]:  # NaN, inf or beyond the geometric bound
                skipped += 1
                continue
            g = groups.setdefault(id(m), (m, [], []))
            g[1].append(name)
            g[2].append(v)
        ordered = [(m, nm, np.asarray(z, dtype=float)) for m, nm, z in
                   sorted(groups.values(), key=lambda g: self._order[id(g[0])])]
        return SplitReadings(ordered, unknown, skipped)

    def evaluate(self, x: Array, readings: Mapping[str, float]) -> tuple[Array, Evaluation]:
        """Stack all models for the finite readings given: ``(z, Evaluation)`` (unknown names ignored)."""
        groups = self.split(readings).groups
        if not groups:
            return np.zeros(0), Evaluation([], np.zeros(0), np.zeros((0, self.layout.size)), np.zeros(0))
        evs = [m.evaluate(x, nm) for m, nm, _ in groups]
        z = np.concatenate([g[2] for g in groups])
        return z, Evaluation([n for e in evs for n in e.names], np.concatenate([e.h for e in evs]),
                             np.vstack([e.H for e in evs]), np.concatenate([e.sigma for e in evs]))

    def predict(self, x: Array) -> dict[str, float]:
        """Noise-free readings of every sensor at state ``x``: an estimation state, or a robot state
        ``q`` (rates, biases and strains zero)."""
        out: dict[str, float] = {}
        x = self.layout.full(x)
        for m in self.models:
            e = m.evaluate(x)
            out.update(zip(e.names, e.h.tolist()))
        return out
