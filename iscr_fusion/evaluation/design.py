"""Routing design (``iscr-fusion design``): string routings that minimise the expected posterior
tip-position uncertainty over the robot's workspace.

Objective
---------
For one segment with coefficients ``c`` (``n_c``) and workspace shapes ``x_k`` (``k = 1..K``), the
posterior information of ``c`` at ``x_k`` with every sensor and the prior is::

    I_k(theta) = Lambda + T_k + sum_i g_ik g_ik^T,    g_ik = (dl_i/dc)(c_k)^T / sigma_i

``Lambda`` the prior information of ``c``, ``T_k`` the tendons' information at ``x_k``
(:func:`~iscr_fusion.evaluation.observability.information`) and ``g_ik`` the noise-whitened
reading Jacobian (seed eq. 6, :class:`~iscr_fusion.kinematics.routing.PathSet`) of string ``i``
with routing parameters ``theta_i``.  The criteria, averaged over the shapes, are:

* ``tip``: ``mean_k trace(A_k I_k^-1 A_k^T)`` [m^2], ``A_k = dp_tip/dc`` the robot's tip-position
  Jacobian (base frame) at ``x_k``: the expected squared posterior tip-position error.  The
  information matrix is block diagonal over chain elements (no sensor couples two), so the
  robot's tip variance is the sum of these per-segment terms and the joints' term: optimising
  every segment on its own minimises the robot's expected tip variance.
* ``A``: ``mean_k trace(I_k^-1)`` [(1/m)^2] (A-optimal design).
* ``D``: ``mean_k log det(I_k^-1)`` (D-optimal design).

Unmodelled axial strain.  The modal model is inextensible, but a tendon-driven backbone shortens
under its tendons' tension.  A uniform axial strain ``epsilon`` of the segment changes every string
and tendon reading by ``epsilon d_i``, ``d_i = int_0^end |e3 + r_i'|^-1 ds`` at the straight shape
(:func:`stretch_sensitivity`), which an estimator that ignores it reads as curvature and torsion:
the tip moves by ``b_k = A_k I_k^-1 (sum_i g_ik d_i / sigma_i + tendons' term)`` per unit strain.
With an axial strain ``epsilon_k`` per shape (a scenario's rod gives it; else a flag; default 0) the
``tip`` criterion is the expected squared tip error ``trace(A_k I_k^-1 A_k^T) + epsilon_k^2 |b_k|^2``
(and ``A`` gains ``epsilon_k^2 |I_k^-1 (...)|^2``): designs whose strings confuse a uniform
shortening with torsion (helices of one handedness, as the spacing forces) pay for it.

Figures are reported as standard deviations: ``sqrt(tip)`` [mm], ``sqrt(A / n_c)`` [1/m] and
``exp(D / (2 n_c))`` [1/m] (the geometric-mean coefficient std).

Routing families
----------------
* ``helical`` (the default): per string its phase, radius, helical turns and end point; a string
  whose turns come out below :data:`TURNS_SNAP` is written as ``parallel``.
* ``table``: per string the phase and radius at ``knots`` points evenly spaced over ``[0, L]``
  (written as a ``table`` routing, whose cubic splines of ``r_x, r_y`` are what is evaluated)
  and the end point; it starts from the best helical designs, so it searches a superset.

Manufacturability constraints (:class:`Constraints`)
----------------------------------------------------
``radius`` range ``[r_min, r_max]`` [m] (at every arc length for tables), a minimum angular
spacing between any two strings at every arc length where both exist (whatever their radii;
tendons are not considered), at most ``max_turns`` helical revolutions over the segment (for a
table, the net winding of its phase over ``[0, L]``, with at most 90 deg between knots) and
``end >= min_end``.  Strings that keep their spacing cannot cross, so a start fixes their cyclic
order and the spacing becomes smooth constraints on phase differences (exact for helices, on an
arc-length grid for tables); every result is re-checked on :data:`CHECK_POINTS` arc lengths.

Optimiser
---------
SLSQP (scipy) in scaled variables (phase in rad, the others mapped to ``[0, 1]`` or ``[-1, 1]``)
from several starts: the input design (projected into the bounds) and random ones drawn from
``numpy.random.default_rng([seed, segment index])``, so a seed gives one result.  The gradient is
by forward differences in which only the perturbed string's Jacobians are recomputed (one
vectorised :class:`PathSet` for all perturbations).  The best feasible result wins.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize

from .._typing import Array
from ..errors import IscrFusionError
from ..estimation.models import SensorSuite, StateLayout
from ..kinematics.robot import Robot
from ..kinematics.routing import PathSet, PathSpec, Routing, gauss_legendre
from ..kinematics.segment import Segment
from .observability import ObservabilityReport, SegmentObservability, information, prior_information

CRITERIA = ("A", "D", "tip")
"""Design criteria (module docstring)."""
FAMILIES = ("helical", "table")
"""Routing families the optimiser searches."""
DEFAULT_MIN_SPACING_DEG = 15.0
"""Minimum angle [deg] between two strings when neither the description nor a flag gives one."""
DEFAULT_MAX_TURNS = 1.0
"""Largest helical turns over a segment when neither the description nor a flag gives it."""
DEFAULT_MIN_END_FRACTION = 0.25
"""Shortest string, as a fraction of the segment length, when no ``min_end`` is given."""
DEFAULT_STARTS = 8
"""Optimiser starts per segment."""
DEFAULT_KNOTS = 7
"""Knots of a ``table`` routing (evenly spaced over the segment)."""
MAX_ITERATIONS = 200
"""SLSQP iterations per start."""
FTOL = 1e-10
"""SLSQP tolerance on the scaled objective."""
FD_STEP = 1e-6
"""Forward-difference step in the scaled variables."""
TURNS_SNAP = 1e-3
"""Helical strings with fewer turns are written as ``parallel``."""
SPACING_MARGIN_DEG = 0.01
"""The optimiser keeps strings this much wider apart than required, so that the rounded
numbers of the written description still satisfy the spacing."""
CHECK_POINTS = 2001
"""Arc lengths at which a design is checked against its constraints."""
CHECK_TOL = 1e-9
"""Relative tolerance of the bound checks on turns and end."""
GEOMETRY_TOL = 5e-5
"""Tolerance [m] of the radius and spacing checks (50 um, far below a drilled hole's: a splined
table may bulge about 20 um between the arc lengths its constraints are imposed at); the spacing
is checked as arc length at the smaller radius."""
MAX_KNOT_STEP = np.pi / 2
"""Largest phase change between two table knots [rad]."""
TABLE_STARTS = 2
"""Table routings start from this many of the best helical designs."""
TABLE_GRID = 4
"""Arc lengths per knot interval at which a table's constraints are imposed."""


class DesignError(IscrFusionError):
    """The design problem has no solution (constraints that no routing satisfies, no strings)."""


# --------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class Constraints:
    """Manufacturability bounds of one segment's strings.

    radius : ``(r_min, r_max)`` [m].  min_spacing_deg : minimum angle between strings [deg].
    max_turns : largest ``|turns|`` [revolutions over the segment].  min_end : shortest end [m].
    """

    radius: tuple[float, float]
    min_spacing_deg: float
    max_turns: float
    min_end: float

    def check(self, n_strings: int, length: float, where: str) -> None:
        """Raise :class:`DesignError` (one line naming ``where``) when no routing can satisfy these."""
        r0, r1 = self.radius
        if not (np.isfinite(r0) and np.isfinite(r1)) or r0 <= 0 or r1 < r0:
            raise DesignError(f"{where}: radius range must be 0 < min <= max, got [{r0:g}, {r1:g}] m")
        if not 0 <= self.min_spacing_deg < 180:
            raise DesignError(f"{where}: minimum spacing must be in [0, 180) deg, got {self.min_spacing_deg:g}")
        if n_strings * self.min_spacing_deg > 360.0 + 1e-9:
            fit = int(np.floor(360.0 / self.min_spacing_deg + 1e-9))
            raise DesignError(f"{where}: {n_strings} strings cannot be {self.min_spacing_deg:g} deg apart "
                              f"(every string starts at s = 0; at most {fit} fit)")
        if self.max_turns < 0 or not np.isfinite(self.max_turns):
            raise DesignError(f"{where}: maximum turns must be >= 0, got {self.max_turns:g}")
        if not 0 < self.min_end <= length + 1e-12:
            raise DesignError(f"{where}: minimum end must be in (0, {length:g}] m (the segment length), "
                              f"got {self.min_end:g}")

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON."""
        return {"radius": list(self.radius), "min_spacing_deg": self.min_spacing_deg,
                "max_turns": self.max_turns, "min_end": self.min_end}


def segment_constraints(robot: Robot, seg: Segment, overrides: dict[str, Any] | None = None) -> Constraints:
    """The constraints of a segment: ``overrides`` (flags), else the segment's ``design`` block, else
    the defaults (the radius range of its present strings, :data:`DEFAULT_MIN_SPACING_DEG`,
    :data:`DEFAULT_MAX_TURNS`, :data:`DEFAULT_MIN_END_FRACTION` of its length)."""
    given: dict[str, Any] = {}
    for e in robot.description.get("chain", []):
        if e.get("name") == seg.name:
            given.update(e.get("design", {}))
    given.update({k: v for k, v in (overrides or {}).items() if v is not None})
    if "radius" in given:
        radius = (float(given["radius"][0]), float(given["radius"][1]))
    else:
        radii = [_max_radius(p.routing) for p in seg.strings.paths]
        if not radii:
            raise DesignError(f"{seg.name}: no strings to take the radius range from (give design.radius "
                              "in the description or --radius MIN MAX)")
        radius = (min(radii), max(radii))
    return Constraints(radius, float(given.get("min_spacing_deg", DEFAULT_MIN_SPACING_DEG)),
                       float(given.get("max_turns", DEFAULT_MAX_TURNS)),
                       float(given.get("min_end", DEFAULT_MIN_END_FRACTION * seg.length)))


def _max_radius(r: Routing) -> float:
    if r.kind != "table":
        return float(r.radius)
    return float(np.max(np.hypot(r.table_rx, r.table_ry)))


# --------------------------------------------------------------------------- one designed string
@dataclass(frozen=True)
class StringRouting:
    """One string's routing: ``kind`` (parallel, helical, table), ``end`` [m], ``sigma`` [m] and
    radius [m], phase [rad], turns, or the table ``s, rx, ry`` [m]."""

    name: str
    sigma: float
    kind: str
    end: float
    radius: float = 0.0
    phase: float = 0.0
    turns: float = 0.0
    table_s: tuple[float, ...] = ()
    table_rx: tuple[float, ...] = ()
    table_ry: tuple[float, ...] = ()

    @classmethod
    def from_spec(cls, spec: PathSpec) -> StringRouting:
        """From a string of a loaded robot."""
        r = spec.routing
        return cls(spec.name, float(spec.sigma), r.kind, float(spec.end), float(r.radius), float(r.phase),
                   float(r.turns), tuple(r.table_s), tuple(r.table_rx), tuple(r.table_ry))

    def routing(self, length: float) -> Routing:
        """The kinematics' :class:`Routing` of this string on a segment of ``length``."""
        return Routing(self.kind, radius=self.radius, phase=self.phase, turns=self.turns, segment_length=length,
                       table_s=self.table_s, table_rx=self.table_rx, table_ry=self.table_ry)

    def spec(self, length: float) -> PathSpec:
        """The :class:`PathSpec` of this string."""
        return PathSpec(self.name, self.routing(length), self.end, self.sigma)

    def fields(self, length: float) -> dict[str, Any]:
        """Its routing keys as in a robot description (section 2): ``routing`` and ``radius``,
        ``phase_deg``, ``turns`` or ``table``, and ``end`` (None: the full length)."""
        out: dict[str, Any] = {"routing": self.kind, "end": self.end if self.end < length - 1e-12 else None}
        if self.kind == "table":
            out["table"] = {"s": list(self.table_s), "rx": list(self.table_rx), "ry": list(self.table_ry)}
        else:
            out["radius"] = self.radius
            out["phase_deg"] = float(np.rad2deg(self.phase) % 360.0)
            if self.kind == "helical":
                out["turns"] = self.turns
        return out

    def describe(self, length: float) -> str:
        """One line: kind, geometry, end."""
        end = f"end {self.end:.4g} m" if self.end < length - 1e-12 else "full length"
        if self.kind == "table":
            return f"{self.name}: table of {len(self.table_s)} knots, {end}"
        geo = f"r = {self.radius * 1e3:.4g} mm, phase {np.rad2deg(self.phase) % 360:.2f} deg"
        if self.kind == "helical":
            geo += f", {self.turns:+.3f} turns"
        return f"{self.name}: {self.kind}, {geo}, {end}"


def string_names(seg: Segment, n: int, taken: set[str]) -> list[str]:
    """Names of a segment's ``n`` designed strings: its first ``n`` strings keep theirs; new ones are
    ``<segment>/s<k>`` with the smallest ``k`` above the present count not ``taken``."""
    names = list(seg.strings.names[:n])
    k = len(seg.strings)
    while len(names) < n:
        k += 1
        cand = f"{seg.name}/s{k}"
        if cand not in taken and cand not in names:
            names.append(cand)
    return names


# --------------------------------------------------------------------------- objective
class SegmentProblem:
    """The design objective of one segment over workspace shapes (module docstring).

    Parameters
    ----------
    robot, seg : the robot and the segment to design.  states : robot states of the workspace.
    criterion : ``tip``, ``A`` or ``D``.
    """

    def __init__(self, robot: Robot, seg: Segment, states: Sequence[Array], criterion: str,
                 axial_strain: float | Sequence[float] = 0.0) -> None:
        if criterion not in CRITERIA:
            raise DesignError(f"criterion must be one of {', '.join(CRITERIA)}, not {criterion!r}")
        if not len(states):
            raise DesignError("the workspace has no shapes")
        self.seg = seg
        self.criterion = criterion
        layout = StateLayout(robot)
        suite = SensorSuite(layout)
        sl = robot.slices[seg.name]
        lam = prior_information(layout)[sl, sl]
        self.coefficients = np.array([np.asarray(x)[sl] for x in states])
        self.fixed = np.array([lam + information(suite, x, {"tendons"})[sl, sl] for x in states])
        self.weights = np.array([robot.tip_jacobian(x)[:3, sl] for x in states]) if criterion == "tip" else None
        self.strain = np.broadcast_to(np.asarray(axial_strain, dtype=float), (len(states),)).copy()
        if len(seg.tendons):
            dt = stretch_sensitivity(seg.tendons.paths, seg.quadrature_order) / seg.tendons.sigmas
            self.tendon_bias = np.array([(seg.tendons.jacobian(c) / seg.tendons.sigmas[:, None]).T @ dt
                                         for c in self.coefficients])
        else:
            self.tendon_bias = np.zeros_like(self.coefficients)

    def jacobians(self, strings: Sequence[StringRouting]) -> Array:
        """Whitened reading Jacobians ``g_ik`` of the given strings at every shape, with their whitened
        stretch sensitivity ``d_i`` as a last column: (K, m, n_c + 1)."""
        L = self.seg.length
        specs = [s.spec(L) for s in strings]
        ps = PathSet(specs, L, self.seg.modes, self.seg.quadrature_order)
        sig = np.array([s.sigma for s in strings])
        G = np.stack([ps.jacobian(c) for c in self.coefficients]) / sig[None, :, None]
        d = stretch_sensitivity(specs, self.seg.quadrature_order) / sig
        out: Array = np.concatenate([G, np.broadcast_to(d[None, :, None], G.shape[:2] + (1,))], axis=-1)
        return out

    def values(self, Gd: Array) -> Array:
        """The criterion for :meth:`jacobians` ``Gd`` of shape (..., K, m, n_c + 1); shape (...)."""
        G, d = Gd[..., :-1], Gd[..., -1]
        info = self.fixed + np.einsum("...kin,...kim->...knm", G, G)
        out: Array
        if self.criterion == "D":
            out = -np.mean(np.linalg.slogdet(info)[1], axis=-1)
            return out
        if self.criterion == "A":
            n = info.shape[-1]
            P = np.linalg.solve(info, np.broadcast_to(np.eye(n), info.shape))
            a = np.trace(P, axis1=-2, axis2=-1)
            if self.strain.any():
                y = np.einsum("...kin,...ki->...kn", G, d) + self.tendon_bias
                a = a + self.strain**2 * np.sum(np.einsum("...knm,...km->...kn", P, y) ** 2, axis=-1)
            out = np.mean(a, axis=-1)
            return out
        assert self.weights is not None
        At = np.broadcast_to(np.swapaxes(self.weights, -1, -2), info.shape[:-1] + (3,))
        X = np.linalg.solve(info, At)
        var = np.einsum("kan,...kna->...k", self.weights, X)
        if not self.strain.any():
            out = np.mean(var, axis=-1)
            return out
        y = np.einsum("...kin,...ki->...kn", G, d) + self.tendon_bias  # sum_i g_ik d_i + tendons
        bias = np.einsum("...kna,...kn->...ka", X, y)  # A_k I_k^-1 y_k, per unit strain [m]
        out = np.mean(var + self.strain**2 * np.sum(bias**2, axis=-1), axis=-1)
        return out

    def value(self, strings: Sequence[StringRouting]) -> float:
        """The criterion of a design."""
        return float(self.values(self.jacobians(strings)))

    def figure(self, value: float) -> float:
        """The criterion as a standard deviation: mm (tip) or 1/m (A, D)."""
        n = self.fixed.shape[-1]
        if self.criterion == "tip":
            return float(np.sqrt(max(value, 0.0)) * 1e3)
        if self.criterion == "A":
            return float(np.sqrt(max(value, 0.0) / n))
        return float(np.exp(value / (2 * n)))


def stretch_sensitivity(paths: Sequence[PathSpec], order: int) -> Array:
    """``dl_i/d(epsilon)`` [m] of each path at the straight shape for a uniform axial strain ``epsilon``
    of the backbone: ``l = int_0^end |(1 + epsilon) e3 + r'| ds`` gives ``int_0^end |e3 + r'|^-1 ds``
    (Gauss–Legendre, ``order`` nodes per panel of the routing)."""
    out = np.zeros(len(paths))
    for i, p in enumerate(paths):
        nodes, w = gauss_legendre(p.routing.breakpoints(p.end), order)
        _, dr = p.routing.offsets(nodes)
        out[i] = np.sum(w / np.sqrt(1.0 + np.sum(dr**2, axis=1)))
    return out


FIGURE_UNITS = {"tip": "mm (RMS tip std)", "A": "1/m (RMS coefficient std)",
                "D": "1/m (geometric-mean coefficient std)"}


# --------------------------------------------------------------------------- routing families
class _Family:
    """Scaled optimisation variables <-> designed strings, their bounds and constraints.

    Strings cannot cross without breaking the spacing, so their cyclic order at ``s = 0`` is kept by
    any feasible design: :meth:`prepare` lifts a start's phases to ``0 <= phi < 2 pi`` and fixes that
    order, after which the spacing of every pair ``i`` before ``j`` is the smooth condition
    ``delta <= phi_j(s) - phi_i(s) <= 2 pi - delta`` (no wrapping) where both strings exist.
    """

    per: int = 0
    phase_cols: slice = slice(0, 1)

    def __init__(self, names: list[str], sigmas: list[float], length: float, cons: Constraints) -> None:
        self.names, self.sigmas, self.length, self.cons = names, sigmas, length, cons
        self.n = len(names)
        self.free = np.zeros((self.n, self.per), dtype=bool)
        self.base = np.zeros((self.n, self.per))
        self.delta = float(np.deg2rad(cons.min_spacing_deg + SPACING_MARGIN_DEG)) if cons.min_spacing_deg > 0 else 0.0
        self.spaced = cons.min_spacing_deg > 0 and self.n > 1
        self.pairs: list[tuple[int, int]] = []
        self.order: list[int] = list(range(self.n))

    def full(self, u: Array) -> Array:
        th = self.base.copy()
        th[self.free] = u
        return th

    def decode(self, u: Array) -> list[StringRouting]:
        th = self.full(u)
        return [self.string(i, th[i]) for i in range(self.n)]

    def prepare(self, u: Array) -> Array:
        """Lift the start ``u``'s phases into ``[0, 2 pi)`` at ``s = 0`` and fix the cyclic order."""
        th = self.full(u)
        phi0 = th[:, self.phase_cols.start]
        shift = np.mod(phi0, 2 * np.pi) - phi0
        th[:, self.phase_cols] += shift[:, None]
        order = np.argsort(th[:, self.phase_cols.start], kind="stable")
        self.order = [int(k) for k in order]
        self.pairs = [(int(order[a]), int(order[b])) for a in range(self.n) for b in range(a + 1, self.n)]
        out: Array = th[self.free]
        return out

    def string(self, i: int, th: Array) -> StringRouting:
        raise NotImplementedError

    def radius(self, v: Array | float) -> Array:
        r0, r1 = self.cons.radius
        return np.asarray(r0 + (r1 - r0) * np.asarray(v, dtype=float))

    def end(self, v: float) -> float:
        return float(self.cons.min_end + (self.length - self.cons.min_end) * v)

    def end_scaled(self, e: float) -> float:
        span = self.length - self.cons.min_end
        return float(np.clip((e - self.cons.min_end) / span, 0.0, 1.0)) if span > 0 else 0.0

    def radius_scaled(self, r: float) -> float:
        r0, r1 = self.cons.radius
        return float(np.clip((r - r0) / (r1 - r0), 0.0, 1.0)) if r1 > r0 else 0.0

    def bounds(self) -> list[tuple[float | None, float | None]]:
        raise NotImplementedError

    def constraints(self) -> list[Any]:
        raise NotImplementedError


class _Helical(_Family):
    """Per string ``[phase (rad), radius (0..1), turns (-1..1 of max_turns), end (0..1)]``.

    The phase difference of two helices is affine in ``s``, so their spacing holds on
    ``[0, min(end_i, end_j)]`` exactly when it holds at both ends: four smooth constraints per pair.
    """

    per = 4

    def __init__(self, names: list[str], sigmas: list[float], length: float, cons: Constraints) -> None:
        super().__init__(names, sigmas, length, cons)
        self.free[:, 0] = True
        self.free[:, 1] = cons.radius[1] > cons.radius[0]
        self.free[:, 2] = cons.max_turns > 0
        self.free[:, 3] = cons.min_end < length - 1e-12
        self.base[:, 3] = 1.0 if cons.min_end >= length - 1e-12 else 0.0

    def string(self, i: int, th: Array) -> StringRouting:
        return StringRouting(self.names[i], self.sigmas[i], "helical", self.end(th[3]), float(self.radius(th[1])),
                             float(th[0]), float(th[2] * self.cons.max_turns))

    def encode(self, strings: Sequence[StringRouting]) -> Array:
        th = self.base.copy()
        T = self.cons.max_turns
        for i, s in enumerate(strings):
            if s.kind == "table":
                phi = np.unwrap(np.arctan2(s.table_ry, s.table_rx))
                phase, turns, r = phi[0], (phi[-1] - phi[0]) / (2 * np.pi), _max_radius(s.routing(self.length))
            else:
                phase, turns, r = s.phase, s.turns, s.radius
            th[i] = [phase, self.radius_scaled(r), np.clip(turns / T, -1, 1) if T > 0 else 0.0,
                     self.end_scaled(s.end)]
        out: Array = th[self.free]
        return out

    def random(self, rng: np.random.Generator) -> Array:
        spacing = 2 * np.pi / self.n
        th = self.base.copy()
        jitter = rng.normal(scale=0.15 * spacing, size=self.n)
        th[:, 0] = rng.uniform(0, 2 * np.pi) + spacing * np.arange(self.n) + jitter
        th[:, 1] = rng.uniform(0, 1, self.n)
        th[:, 2] = rng.uniform(-1, 1, self.n)
        th[:, 3] = rng.uniform(0, 1, self.n)
        out: Array = th[self.free]
        return out

    def bounds(self) -> list[tuple[float | None, float | None]]:
        lim: list[tuple[float | None, float | None]] = [(None, None), (0.0, 1.0), (-1.0, 1.0), (0.0, 1.0)]
        return [lim[k] for _, k in zip(*np.nonzero(self.free))]

    def _spacing(self, u: Array) -> tuple[Array, Array]:
        th = self.full(u)
        L, T, span, d = self.length, self.cons.max_turns, self.length - self.cons.min_end, self.delta
        e = self.cons.min_end + span * th[:, 3]
        rows = np.zeros((len(self.pairs), 4))
        J = np.zeros((len(self.pairs), 4, self.n, self.per))
        for p, (i, j) in enumerate(self.pairs):
            k = i if e[i] <= e[j] else j
            D = th[j, 0] - th[i, 0]  # phase of j ahead of i at s = 0
            W = 2 * np.pi * T * (th[j, 2] - th[i, 2]) * e[k] / L  # its change up to min(end_i, end_j)
            rows[p] = [D - d, 2 * np.pi - d - D, D + W - d, 2 * np.pi - d - D - W]
            sign = np.array([1.0, -1.0, 1.0, -1.0])
            J[p, :, j, 0], J[p, :, i, 0] = sign, -sign
            dW = np.array([0.0, 0.0, 1.0, -1.0])
            J[p, :, j, 2] = dW * 2 * np.pi * T * e[k] / L
            J[p, :, i, 2] = -J[p, :, j, 2]
            J[p, :, k, 3] += dW * 2 * np.pi * T * (th[j, 2] - th[i, 2]) * span / L
        return rows.ravel(), J.reshape(4 * len(self.pairs), -1)[:, self.free.ravel()]

    def constraints(self) -> list[Any]:
        if not self.spaced:
            return []
        return [{"type": "ineq", "fun": lambda u: self._spacing(u)[0], "jac": lambda u: self._spacing(u)[1]}]

    def snap(self, strings: list[StringRouting]) -> list[StringRouting]:
        """Helical strings with ``|turns| < TURNS_SNAP`` become parallel."""
        return [replace(s, kind="parallel", turns=0.0) if s.kind == "helical" and abs(s.turns) < TURNS_SNAP else s
                for s in strings]


class _Table(_Family):
    """Per string ``[phase at K knots (rad), radius at K knots (0..1), end (0..1)]``.

    The offsets ``r(s)`` are the cubic splines through the knots (linear in the knot values), so
    the radius and spacing constraints, imposed on :data:`TABLE_GRID` arc lengths per knot
    interval over the whole table ``[0, L]`` (also beyond a string's end: conservative), have
    analytic Jacobians.  No knot interval winds faster than a ``max_turns`` helix (and never more
    than 90 deg), which also bounds the net winding by ``max_turns``.
    """

    def __init__(self, names: list[str], sigmas: list[float], length: float, cons: Constraints, knots: int) -> None:
        self.per = 2 * knots + 1
        self.phase_cols = slice(0, knots)
        super().__init__(names, sigmas, length, cons)
        self.knots = np.linspace(0.0, length, knots)
        self.K = knots
        self.free[:, :knots] = True
        self.free[:, knots:2 * knots] = True
        self.free[:, -1] = cons.min_end < length - 1e-12
        self.base[:, -1] = 1.0 if cons.min_end >= length - 1e-12 else 0.0
        grid = np.linspace(0.0, length, TABLE_GRID * (knots - 1) + 1)
        self.spline = np.asarray(CubicSpline(self.knots, np.eye(knots))(grid))  # (M, K): r(grid) = spline @ knots
        self.max_step = min(MAX_KNOT_STEP, 2 * np.pi * cons.max_turns / (knots - 1))

    def string(self, i: int, th: Array) -> StringRouting:
        phi, rho = th[: self.K], self.radius(th[self.K:2 * self.K])
        return StringRouting(self.names[i], self.sigmas[i], "table", self.end(th[-1]),
                             table_s=tuple(float(v) for v in self.knots),
                             table_rx=tuple(float(v) for v in rho * np.cos(phi)),
                             table_ry=tuple(float(v) for v in rho * np.sin(phi)))

    def encode(self, strings: Sequence[StringRouting]) -> Array:
        """From other designs (helices): their offsets at the knots, radius inside the range's
        upper tenth so that the splines start near the bounds."""
        th = self.base.copy()
        for i, s in enumerate(strings):
            r, _ = s.routing(self.length).offsets(self.knots)
            th[i, : self.K] = np.unwrap(np.arctan2(r[:, 1], r[:, 0]))
            th[i, self.K:2 * self.K] = [min(self.radius_scaled(v), 0.9) for v in np.hypot(r[:, 0], r[:, 1])]
            th[i, -1] = self.end_scaled(s.end)
        out: Array = th[self.free]
        return out

    def bounds(self) -> list[tuple[float | None, float | None]]:
        return [(None, None) if k < self.K else (0.0, 1.0) for _, k in zip(*np.nonzero(self.free))]

    def _constraints(self, u: Array) -> tuple[Array, Array]:
        th = self.full(u)
        n, K, S = self.n, self.K, self.spline
        r0, r1 = self.cons.radius
        phi, rho = th[:, :K], self.radius(th[:, K:2 * K])
        c, s_ = np.cos(phi), np.sin(phi)
        X, Y = rho * c, rho * s_
        rx, ry = X @ S.T, Y @ S.T  # (n, M)
        M = S.shape[0]
        q = rx**2 + ry**2
        span = r1 - r0
        rows: list[Array] = []
        jacs: list[Array] = []

        def block(m: int) -> Array:
            return np.zeros((m, n, self.per))

        # radius: r0^2 <= |r(s)|^2 <= r1^2 on the grid
        for i in range(n):
            dq_phi = 2 * (rx[i][:, None] * S * (-Y[i])[None, :] + ry[i][:, None] * S * X[i][None, :])
            dq_rho = 2 * S * span * (rx[i][:, None] * c[i][None, :] + ry[i][:, None] * s_[i][None, :])
            J = block(M)
            J[:, i, :K], J[:, i, K:2 * K] = dq_phi / r1**2, dq_rho / r1**2
            rows += [(q[i] - r0**2) / r1**2, (r1**2 - q[i]) / r1**2]
            jacs += [J, -J]
        # winding rate: |phi_{j+1} - phi_j| <= max_step
        D = np.diff(phi, axis=1)
        J = block(n * (K - 1)).reshape(n, K - 1, n, self.per)
        for i in range(n):
            J[i, np.arange(K - 1), i, np.arange(1, K)] = 1.0
            J[i, np.arange(K - 1), i, np.arange(K - 1)] = -1.0
        J = J.reshape(n * (K - 1), n, self.per)
        rows += [(self.max_step - D).ravel(), (self.max_step + D).ravel()]
        jacs += [-J, J]
        # spacing of neighbours in the cyclic order: theta_next(s) - theta(s) >= delta (theta unwrapped
        # against the knots, + 2 pi from the last string to the first); over the whole table every
        # string is present, so neighbours apart means every pair apart
        if self.spaced:
            lin = np.array([np.interp(np.linspace(0, self.length, M), self.knots, np.eye(K)[k]) for k in range(K)]).T
            ref = phi @ lin.T
            ang = np.arctan2(ry, rx)
            theta = ref + np.mod(ang - ref + np.pi, 2 * np.pi) - np.pi
            # d theta = (rx d ry - ry d rx) / |r|^2, with d(rx, ry) = S d(X, Y) per knot
            gx, gy = -ry[:, :, None] / q[..., None], rx[:, :, None] / q[..., None]
            dth_phi = S[None] * (gx * (-Y)[:, None, :] + gy * X[:, None, :])
            dth_rho = span * S[None] * (gx * c[:, None, :] + gy * s_[:, None, :])
            for a in range(n):
                i, j = self.order[a], self.order[(a + 1) % n]
                J = block(M)
                J[:, j, :K], J[:, j, K:2 * K] = dth_phi[j], dth_rho[j]
                J[:, i, :K], J[:, i, K:2 * K] = -dth_phi[i], -dth_rho[i]
                rows.append(theta[j] - theta[i] + (2 * np.pi if a == n - 1 else 0.0) - self.delta)
                jacs.append(J)
        Jall = np.concatenate(jacs).reshape(-1, n * self.per)[:, self.free.ravel()]
        return np.concatenate(rows), Jall

    def constraints(self) -> list[Any]:
        return [{"type": "ineq", "fun": lambda u: self._constraints(u)[0], "jac": lambda u: self._constraints(u)[1]}]


# --------------------------------------------------------------------------- checks
def violations(strings: Sequence[StringRouting], length: float, cons: Constraints,
               points: int = CHECK_POINTS) -> list[str]:
    """The constraints a design breaks (empty when it satisfies all), checked on ``points`` arc lengths."""
    out = []
    r0, r1 = cons.radius
    s = np.linspace(0.0, length, points)
    ang, alive, radii = [], [], []
    for st in strings:
        r, _ = st.routing(length).offsets(s)
        rad = np.hypot(r[:, 0], r[:, 1])
        on = s <= st.end + 1e-12
        if np.any(rad[on] < r0 - GEOMETRY_TOL) or np.any(rad[on] > r1 + GEOMETRY_TOL):
            out.append(f"{st.name}: radius {rad[on].min() * 1e3:.4g}..{rad[on].max() * 1e3:.4g} mm outside "
                       f"[{r0 * 1e3:.4g}, {r1 * 1e3:.4g}] mm")
        phi = np.unwrap(np.arctan2(r[:, 1], r[:, 0]))
        turns = st.turns if st.kind != "table" else (phi[-1] - phi[0]) / (2 * np.pi)
        if abs(turns) > cons.max_turns * (1 + CHECK_TOL) + 1e-12:
            out.append(f"{st.name}: {turns:+.4g} turns, more than {cons.max_turns:g}")
        if st.kind == "table" and len(st.table_s) > 1:
            step = np.abs(np.diff(np.unwrap(np.arctan2(st.table_ry, st.table_rx))))
            rate = 2 * np.pi * cons.max_turns / length * np.diff(st.table_s)
            if np.any(step > np.minimum(rate, MAX_KNOT_STEP) * (1 + CHECK_TOL) + 1e-12):
                out.append(f"{st.name}: its table winds faster than a {cons.max_turns:g}-turn helix between knots")
        if st.end < cons.min_end * (1 - CHECK_TOL):
            out.append(f"{st.name}: ends at {st.end:.4g} m, before {cons.min_end:.4g} m")
        ang.append(phi)
        alive.append(on)
        radii.append(rad)
    if cons.min_spacing_deg > 0:
        for i in range(len(strings)):
            for j in range(i + 1, len(strings)):
                both = alive[i] & alive[j]
                d = np.abs((ang[i][both] - ang[j][both] + np.pi) % (2 * np.pi) - np.pi)
                tol = GEOMETRY_TOL / np.maximum(np.minimum(radii[i][both], radii[j][both]), 1e-300)
                if d.size and np.any(d < np.deg2rad(cons.min_spacing_deg) - tol):
                    out.append(f"{strings[i].name} and {strings[j].name}: {np.rad2deg(d.min()):.3g} deg apart "
                               f"at s = {s[both][np.argmin(d)]:.4g} m, less than {cons.min_spacing_deg:g}")
    return out


# --------------------------------------------------------------------------- optimiser
@dataclass
class SegmentDesign:
    """The design of one segment: the strings before and after, the criterion values, the starts."""

    name: str
    length: float
    constraints: Constraints
    before: list[StringRouting]
    after: list[StringRouting]
    value_before: float
    value_after: float
    figure_before: float
    figure_after: float
    starts: int
    feasible_starts: int
    violations_before: list[str] = field(default_factory=list)
    axial_strain_rms: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON."""
        def strings(ss: list[StringRouting]) -> list[dict[str, Any]]:
            return [dict(name=s.name, sigma=s.sigma, **_plain_fields(s, self.length)) for s in ss]

        return {"name": self.name, "constraints": self.constraints.to_dict(),
                "strings_before": strings(self.before), "strings_after": strings(self.after),
                "criterion_before": _finite(self.figure_before), "criterion_after": _finite(self.figure_after),
                "starts": self.starts, "feasible_starts": self.feasible_starts,
                "axial_strain_rms": self.axial_strain_rms,
                "input_violations": self.violations_before}


def _plain_fields(s: StringRouting, length: float) -> dict[str, Any]:
    f = s.fields(length)
    if f["end"] is None:
        f["end"] = length
    return f


@dataclass
class DesignResult:
    """Result of :func:`design_robot`."""

    robot: str
    criterion: str
    family: str
    seed: int
    segments: list[SegmentDesign]
    elapsed_s: float = 0.0

    def strings(self) -> dict[str, list[StringRouting]]:
        """Segment name -> its designed strings."""
        return {s.name: s.after for s in self.segments}


def _optimise(problem: SegmentProblem, family: _Family, u0: Array, scale: float) -> tuple[Array, float]:
    owner, cols = np.nonzero(family.free)
    h = FD_STEP

    def fun(u: Array) -> tuple[float, Array]:
        th = family.full(u)
        base = [family.string(i, th[i]) for i in range(family.n)]
        pert = []
        for i, k in zip(owner, cols):
            tp = th[i].copy()
            tp[k] += h
            pert.append(family.string(int(i), tp))
        G_all = problem.jacobians(base + pert)
        G0 = G_all[:, : family.n]
        Gp = np.repeat(G0[None], len(owner), axis=0)
        Gp[np.arange(len(owner)), :, owner] = np.swapaxes(G_all[:, family.n:], 0, 1)
        f0 = float(problem.values(G0))
        grad = (problem.values(Gp) - f0) / h
        return f0 / scale, grad / scale

    u0 = family.prepare(u0)
    res = minimize(fun, u0, jac=True, method="SLSQP", bounds=family.bounds(), constraints=family.constraints(),
                   options={"maxiter": MAX_ITERATIONS, "ftol": FTOL})
    return np.asarray(res.x, dtype=float), float(res.fun) * scale


def design_segment(robot: Robot, seg: Segment, states: Sequence[Array], criterion: str = "tip",
                   n_strings: int | None = None, constraints: Constraints | None = None,
                   starts: int = DEFAULT_STARTS, seed: int = 0, family: str = "helical",
                   knots: int = DEFAULT_KNOTS, string_sigma: float | None = None, index: int = 0,
                   progress: Callable[[], None] | None = None,
                   axial_strain: float | Sequence[float] = 0.0) -> SegmentDesign:
    """Optimise one segment's strings (module docstring).

    Parameters
    ----------
    states : workspace robot states.  n_strings : strings after the design (default: as many as now).
    constraints : default :func:`segment_constraints`.  starts : optimiser starts (the first is the
    input design).  seed, index : the random starts use ``default_rng([seed, index])``.
    family : ``helical`` or ``table`` (``knots`` per table).  string_sigma : noise [m] of new strings
    (default: the segment's first string's).  progress : called after each start.
    """
    if family not in FAMILIES:
        raise DesignError(f"routing family must be one of {', '.join(FAMILIES)}, not {family!r}")
    n = len(seg.strings) if n_strings is None else int(n_strings)
    if n < 1:
        raise DesignError(f"{seg.name}: needs at least one string (--strings N)")
    if family == "table" and knots < 4:
        raise DesignError(f"a table routing needs at least 4 knots, got {knots}")
    if starts < 1:
        raise DesignError(f"needs at least one start, got {starts}")
    cons = constraints or segment_constraints(robot, seg)
    cons.check(n, seg.length, seg.name)
    if family == "table" and not cons.radius[1] > cons.radius[0]:
        raise DesignError(f"{seg.name}: a table routing needs a radius range (its splines are not circles); "
                          f"got [{cons.radius[0]:g}, {cons.radius[1]:g}] m: give --radius MIN MAX or design.radius")
    before = [StringRouting.from_spec(p) for p in seg.strings.paths]
    if string_sigma is None and n > len(before):
        if not before:
            raise DesignError(f"{seg.name}: no strings to take the noise sigma of new strings from "
                              "(give --string-sigma)")
        string_sigma = before[0].sigma
    taken = robot.sensor_names | {s.name for s in robot.segments}
    names = string_names(seg, n, taken)
    sigmas = [before[i].sigma if i < len(before) else float(string_sigma or 0.0) for i in range(n)]
    problem = SegmentProblem(robot, seg, states, criterion, axial_strain)
    rng = np.random.default_rng([seed, index])
    hel = _Helical(names, sigmas, seg.length, cons)
    start_u = [hel.encode(_input_start(before, names, sigmas, seg.length, cons))]
    start_u += [hel.random(rng) for _ in range(starts - 1)]
    scale = abs(problem.value(hel.decode(start_u[0]))) if criterion != "D" else 1.0
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    results: list[tuple[float, list[StringRouting]]] = []
    for u0 in start_u:
        u, _ = _optimise(problem, hel, u0, scale)
        strings = hel.snap(hel.decode(u))
        if not violations(strings, seg.length, cons):
            results.append((problem.value(strings), strings))
        if progress:
            progress()
    feasible_hel = len(results)
    if family == "table":
        tab = _Table(names, sigmas, seg.length, cons, knots)
        seeds = sorted(results, key=lambda r: r[0])[: min(TABLE_STARTS, len(results))] or \
            [(0.0, hel.decode(start_u[0]))]
        results = []
        for _, strings0 in seeds:
            u, _ = _optimise(problem, tab, tab.encode(strings0), scale)
            strings = tab.decode(u)
            if not violations(strings, seg.length, cons):
                results.append((problem.value(strings), strings))
            if progress:
                progress()
    if not results:
        raise DesignError(f"{seg.name}: no start reached a routing that satisfies the constraints "
                          f"({starts} starts); relax them or add --starts")
    best_value, best = min(results, key=lambda r: r[0])
    value_before = problem.value(before) if before else float("inf")
    return SegmentDesign(seg.name, seg.length, cons, before, best, value_before, best_value,
                         problem.figure(value_before), problem.figure(best_value), len(start_u),
                         feasible_hel if family == "helical" else len(results),
                         violations(before, seg.length, cons), float(np.sqrt(np.mean(problem.strain**2))))


def _input_start(before: list[StringRouting], names: list[str], sigmas: list[float], length: float,
                 cons: Constraints) -> list[StringRouting]:
    """The input design as a start: its first strings; new ones bisect the widest gaps at s = 0."""
    out = [replace(b, name=names[i], sigma=sigmas[i]) for i, b in enumerate(before[: len(names)])]
    phases = []
    for s in out:
        r, _ = s.routing(length).offsets(np.zeros(1))
        phases.append(float(np.arctan2(r[0, 1], r[0, 0])))
    while len(out) < len(names):
        if phases:
            p = np.sort(np.mod(phases, 2 * np.pi))
            gaps = np.diff(np.concatenate([p, [p[0] + 2 * np.pi]]))
            k = int(np.argmax(gaps))
            phase = float(p[k] + gaps[k] / 2)
        else:
            phase = 0.0
        i = len(out)
        out.append(StringRouting(names[i], sigmas[i], "parallel", length, cons.radius[1], phase))
        phases.append(phase)
    return out


def design_robot(robot: Robot, states: Sequence[Array], criterion: str = "tip", n_strings: int | None = None,
                 constraints: dict[str, Constraints] | None = None, starts: int = DEFAULT_STARTS, seed: int = 0,
                 family: str = "helical", knots: int = DEFAULT_KNOTS, string_sigma: float | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 axial_strain: dict[str, float | Sequence[float]] | None = None) -> DesignResult:
    """Design every segment with strings (or with ``n_strings``); see :func:`design_segment`.

    ``constraints`` maps segment names to their :class:`Constraints` (default
    :func:`segment_constraints`); ``progress(done, total)`` counts optimiser starts.
    """
    import time
    t0 = time.perf_counter()
    segs = [s for s in robot.segments if len(s.strings) or n_strings]
    if not segs:
        raise DesignError(f"robot {robot.name!r} has no strings to design (give --strings N)")
    cons = {s.name: (constraints or {}).get(s.name) or segment_constraints(robot, s) for s in segs}
    n_of = {s.name: len(s.strings) if n_strings is None else n_strings for s in segs}
    for s in segs:  # every segment's bounds before any work
        cons[s.name].check(n_of[s.name], s.length, s.name)
    per = starts + (min(TABLE_STARTS, starts) if family == "table" else 0)
    total = per * len(segs)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress(done[0], total)

    out = [design_segment(robot, s, states, criterion, n_of[s.name], cons[s.name], starts, seed, family, knots,
                          string_sigma, robot.segments.index(s), tick, (axial_strain or {}).get(s.name, 0.0))
           for s in segs]
    return DesignResult(robot.name, criterion, family, seed, out, time.perf_counter() - t0)


# --------------------------------------------------------------------------- report
REPORT_SET = "all sensors + prior"
"""The sensor set of the before/after table's tip std (the optimised one)."""


def _summary(rep: SegmentObservability | None, robot_rep: ObservabilityReport | None, strings: int) -> dict[str, Any]:
    """Rank, condition and tip std of one segment (``rep``) or of the whole robot (``robot_rep``)."""
    if rep is not None:
        n, rank, cond = len(rep.coefficient_names), rep.rank, rep.condition
        straight, bent = rep.tip_std_mm, rep.tip_std_mm_bent
    else:
        assert robot_rep is not None
        segs = robot_rep.segments
        n, rank = sum(len(s.coefficient_names) for s in segs), sum(s.rank for s in segs)
        sv = np.concatenate([s.singular_values for s in segs]) if segs else np.zeros(0)
        cond = float(sv.max() / sv.min()) if rank == n and sv.size and sv.min() > 0 else float("inf")
        straight, bent = robot_rep.robot_tip_std_mm, robot_rep.robot_tip_std_mm_bent
    tip = {k: {"straight": _finite(straight[k]), "bent_median": _finite(bent.get(k, (np.nan, np.nan))[0]),
               "bent_max": _finite(bent.get(k, (np.nan, np.nan))[1])} for k in straight}
    return {"strings": strings, "rank": rank, "coefficients": n, "condition": _finite(cond), "tip_std_mm": tip}


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def comparison(robots: tuple[Robot, Robot], reports: tuple[ObservabilityReport, ObservabilityReport]
               ) -> dict[str, Any]:
    """Before/after figures per segment and for the whole robot, from the robots before and after
    and their :func:`~iscr_fusion.evaluation.observability.analyze_robot` reports over the same
    shapes (JSON-ready; None stands for infinite)."""
    rows: dict[str, Any] = {}
    for seg0, seg1, r0, r1 in zip(robots[0].segments, robots[1].segments, reports[0].segments, reports[1].segments):
        rows[seg0.name] = {"before": _summary(r0, None, len(seg0.strings)),
                           "after": _summary(r1, None, len(seg1.strings))}
    rows["robot"] = {"before": _summary(None, reports[0], len(robots[0].string_names)),
                     "after": _summary(None, reports[1], len(robots[1].string_names))}
    return rows


def format_comparison(rows: dict[str, Any], key: str = REPORT_SET) -> str:
    """The before/after table (tip std of the sensor set ``key``)."""
    head = (f"{'':8s}{'':8s} {'strings':>7s} {'rank':>6s} {'condition':>10s}   "
            f"{'tip std [mm], ' + key + ':':<40s}")
    sub = f"{'':8s}{'':8s} {'':>7s} {'':>6s} {'':>10s}   {'straight':>9s} {'bent median':>12s} {'bent max':>9s}"
    out = [head, sub]
    for name, row in rows.items():
        for i, when in enumerate(("before", "after")):
            r = row[when]
            t = r["tip_std_mm"][key]
            cond = "inf" if r["condition"] is None else f"{r['condition']:.3g}"
            out.append(f"{name if i == 0 else '':8s}{when:8s} {r['strings']:>7d} "
                       f"{str(r['rank']) + '/' + str(r['coefficients']):>6s} {cond:>10s}   "
                       f"{_fmt(t['straight']):>9s} {_fmt(t['bent_median']):>12s} {_fmt(t['bent_max']):>9s}")
    return "\n".join(out)


def _fmt(v: float | None) -> str:
    return "unobs." if v is None else f"{v:.3f}"
