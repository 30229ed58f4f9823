"""The design space of ``iscr-fusion design``: what a string's routing may be.

Designed strings (:class:`StringRouting`), their manufacturability bounds (:class:`Constraints`),
the scaled optimisation variables of each routing family with their constraints and
analytic constraint Jacobians, and the check of a design against its bounds
(:func:`violations`).  The objective and the optimiser are in :mod:`.design`.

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
tendons are not considered), at most ``max_turns`` helical revolutions over the segment (a table
winds no faster than a ``max_turns`` helix between any two knots, and at most 90 deg) and
``end >= min_end``.  Strings that keep their spacing cannot cross, so a start fixes their cyclic
order and the spacing becomes smooth constraints on phase differences (exact for helices, on an
arc-length grid for tables); every result is re-checked on :data:`CHECK_POINTS` arc lengths.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from .._typing import Array
from ..errors import IscrFusionError
from ..kinematics.robot import Robot
from ..kinematics.routing import PathSpec, Routing
from ..kinematics.segment import Segment

FAMILIES = ("helical", "table")
"""Routing families the optimiser searches."""
DEFAULT_MIN_SPACING_DEG = 15.0
"""Minimum angle [deg] between two strings when neither the description nor a flag gives one."""
DEFAULT_MAX_TURNS = 1.0
"""Largest helical turns over a segment when neither the description nor a flag gives it."""
DEFAULT_MIN_END_FRACTION = 0.25
"""Shortest string, as a fraction of the segment length, when no ``min_end`` is given."""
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


# --------------------------------------------------------------------------- routing families
class Family:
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


class HelicalFamily(Family):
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


class TableFamily(Family):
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
