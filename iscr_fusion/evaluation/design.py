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

Optimiser
---------
SLSQP (scipy) in scaled variables (phase in rad, the others mapped to ``[0, 1]`` or ``[-1, 1]``)
from several starts: the input design (projected into the bounds) and random ones drawn from
``numpy.random.default_rng([seed, segment index])``, so a seed gives one result.  The gradient is
by forward differences in which only the perturbed string's Jacobians are recomputed (one
vectorised :class:`PathSet` for all perturbations).  The best feasible result wins.

The design space (strings, bounds, routing families, checks) is :mod:`.design_space`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from .._typing import Array
from ..estimation.models import SensorSuite, StateLayout
from ..kinematics.robot import Robot
from ..kinematics.routing import PathSet, PathSpec, gauss_legendre
from ..kinematics.segment import Segment
from ..parallel import Engine, Pool, run_tasks
from .design_space import (
    FAMILIES,
    Constraints,
    DesignError,
    Family,
    HelicalFamily,
    StringRouting,
    TableFamily,
    segment_constraints,
    string_names,
    violations,
)
from .observability import ObservabilityReport, SegmentObservability, information, prior_information

__all__ = ["CRITERIA", "FAMILIES", "Constraints", "DesignError", "DesignResult", "SegmentDesign",
           "SegmentProblem", "StringRouting", "comparison", "design_robot", "design_segment",
           "format_comparison", "segment_constraints", "stretch_sensitivity", "string_names", "violations"]

CRITERIA = ("A", "D", "tip")
"""Design criteria (module docstring)."""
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
TABLE_STARTS = 2
"""Table routings start from this many of the best helical designs."""


# --------------------------------------------------------------------------- objective
class SegmentProblem:
    """The design objective of one segment over workspace shapes (module docstring).

    Parameters
    ----------
    robot, seg : the robot and the segment to design.  states : robot states of the workspace.
    criterion : ``tip``, ``A`` or ``D``.  axial_strain : the unmodelled axial strain ``epsilon_k``
    (-) of the segment, one for all shapes or one per shape (0: the criterion is the variance alone).
    """

    def __init__(self, robot: Robot, seg: Segment, states: Sequence[Array], criterion: str,
                 axial_strain: float | Sequence[float] = 0.0) -> None:
        if criterion not in CRITERIA:
            raise DesignError(f"criterion must be one of {', '.join(CRITERIA)}, not {criterion!r}")
        if not len(states):
            raise DesignError("the workspace has no shapes")
        self.seg = seg
        self.criterion = criterion
        layout = StateLayout(robot, axial_strain=False)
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
        if self.criterion == "D":
            return np.asarray(-np.mean(np.linalg.slogdet(info)[1], axis=-1), dtype=np.float64)
        if self.criterion == "A":
            n = info.shape[-1]
            P = np.linalg.solve(info, np.broadcast_to(np.eye(n), info.shape))
            a = np.trace(P, axis1=-2, axis2=-1)
            if self.strain.any():
                y = np.einsum("...kin,...ki->...kn", G, d) + self.tendon_bias
                a = a + self.strain**2 * np.sum(np.einsum("...knm,...km->...kn", P, y) ** 2, axis=-1)
            return np.asarray(np.mean(a, axis=-1), dtype=np.float64)
        assert self.weights is not None
        At = np.broadcast_to(np.swapaxes(self.weights, -1, -2), info.shape[:-1] + (3,))
        X = np.linalg.solve(info, At)
        var = np.einsum("kan,...kna->...k", self.weights, X)
        if not self.strain.any():
            return np.asarray(np.mean(var, axis=-1), dtype=np.float64)
        y = np.einsum("...kin,...ki->...kn", G, d) + self.tendon_bias  # sum_i g_ik d_i + tendons
        bias = np.einsum("...kna,...kn->...ka", X, y)  # A_k I_k^-1 y_k, per unit strain [m]
        return np.asarray(np.mean(var + self.strain**2 * np.sum(bias**2, axis=-1), axis=-1), dtype=np.float64)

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


def _optimise(problem: SegmentProblem, family: Family, u0: Array, scale: float) -> tuple[Array, float]:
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


def _optimise_start(problem: SegmentProblem, family: Family, u0: Array, scale: float) -> Array:
    """One optimiser start (a task of :func:`~iscr_fusion.parallel.run_tasks`): the optimum's parameters."""
    return _optimise(problem, family, u0, scale)[0]


def design_segment(robot: Robot, seg: Segment, states: Sequence[Array], criterion: str = "tip",
                   n_strings: int | None = None, constraints: Constraints | None = None,
                   starts: int = DEFAULT_STARTS, seed: int = 0, family: str = "helical",
                   knots: int = DEFAULT_KNOTS, string_sigma: float | None = None, index: int = 0,
                   progress: Callable[[], None] | None = None,
                   axial_strain: float | Sequence[float] = 0.0, engine: Engine | Pool | None = None) -> SegmentDesign:
    """Optimise one segment's strings (module docstring).

    Parameters
    ----------
    states : workspace robot states.  n_strings : strings after the design (default: as many as now).
    constraints : default :func:`segment_constraints`.  starts : optimiser starts (the first is the
    input design).  seed, index : the random starts use ``default_rng([seed, index])``.
    family : ``helical`` or ``table`` (``knots`` per table).  string_sigma : noise [m] of new strings
    (default: the segment's first string's).  progress : called after each start.  engine : where
    the starts run (:mod:`iscr_fusion.parallel`; default this process); every start is drawn here
    from ``seed``, so the result does not depend on where they run.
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
    hel = HelicalFamily(names, sigmas, seg.length, cons)
    start_u = [hel.encode(_input_start(before, names, sigmas, seg.length, cons))]
    start_u += [hel.random(rng) for _ in range(starts - 1)]
    scale = abs(problem.value(hel.decode(start_u[0]))) if criterion != "D" else 1.0
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    run = engine or Engine()
    tick = None if progress is None else (lambda i, r: progress())
    results: list[tuple[float, list[StringRouting]]] = []
    for u in run_tasks(_optimise_start, [(problem, hel, u0, scale) for u0 in start_u], run, tick, "design-start"):
        strings = hel.snap(hel.decode(u))
        if not violations(strings, seg.length, cons):
            results.append((problem.value(strings), strings))
    feasible_hel = len(results)
    if family == "table":
        tab = TableFamily(names, sigmas, seg.length, cons, knots)
        seeds = sorted(results, key=lambda r: r[0])[: min(TABLE_STARTS, len(results))] or \
            [(0.0, hel.decode(start_u[0]))]
        results = []
        for u in run_tasks(_optimise_start, [(problem, tab, tab.encode(s0), scale) for _, s0 in seeds], run, tick,
                           "design-table"):
            strings = tab.decode(u)
            if not violations(strings, seg.length, cons):
                results.append((problem.value(strings), strings))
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
                 axial_strain: dict[str, float | Sequence[float]] | None = None,
                 engine: Engine | None = None) -> DesignResult:
    """Design every segment with strings (or with ``n_strings``); see :func:`design_segment`.

    ``constraints`` maps segment names to their :class:`Constraints` (default
    :func:`segment_constraints`); ``progress(done, total)`` counts optimiser starts; ``engine``
    says where the starts run (default this process).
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

    with Pool(engine or Engine()) as pool:
        out = [design_segment(robot, s, states, criterion, n_of[s.name], cons[s.name], starts, seed, family, knots,
                              string_sigma, robot.segments.index(s), tick, (axial_strain or {}).get(s.name, 0.0),
                              pool)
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
