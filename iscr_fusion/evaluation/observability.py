"""Observability analysis of a string / tendon design (``iscr-fusion analyze``).

Per segment, at the straight shape, the noise-whitened string Jacobian ``R^-1/2 dz/dc`` is
decomposed by SVD: its singular values (in units of 1/noise per 1/m of coefficient), rank
(singular values above ``1e-9`` of the largest) and condition number.  Its null space holds
the coefficient directions the strings cannot see; a coefficient whose unit vector lies mostly
(projector diagonal > 0.5) in that null space is reported as *unobservable without the prior*.

The posterior tip-position standard deviation is ``sqrt(trace(J_p P J_p^T))`` [mm] (the RMS
3D error), with ``P`` the information inverse for three sensor sets: strings alone; strings,
tendons and encoders; and all sensors with the prior.  Robot-level figures use the whole
state; segment-level ones the segment's tip in its own base frame.

No sensor couples two chain elements (strings and tendons see their own segment's coefficients,
encoders their own joint, the prior is diagonal), so the information matrix is block diagonal
and the robot's tip variance is the sum of one term per element: ``iscr-fusion design``
(:mod:`iscr_fusion.evaluation.design`) optimises each segment's term with the functions here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..estimation.models import SensorSuite, StateLayout
from ..kinematics.robot import Robot
from ..kinematics.segment import Segment

RANK_TOL = 1e-9
UNOBSERVABLE_FRACTION = 0.5


@dataclass
class SegmentObservability:
    """Observability of one segment's coefficients from its strings (straight shape)."""

    name: str
    coefficient_names: list[str]
    singular_values: Array
    rank: int
    condition: float
    unobservable: list[str]
    null_directions: list[Array]
    tip_std_mm: dict[str, float] = field(default_factory=dict)  # straight shape
    tip_std_mm_bent: dict[str, tuple[float, float]] = field(default_factory=dict)  # median, max
    rank_bent_min: int = 0


@dataclass
class ObservabilityReport:
    """Result of :func:`analyze_robot`; :meth:`format` gives the terminal table."""

    robot: str
    segments: list[SegmentObservability]
    robot_tip_std_mm: dict[str, float]
    robot_tip_std_mm_bent: dict[str, tuple[float, float]]
    samples: int
    bend_deg: float
    workspace: str = ""
    """What the bent shapes are, when not random (e.g. ``scenario tip_load``)."""
    robot_tip_std_mm_samples: dict[str, list[float]] = field(default_factory=dict)
    """The robot tip std of every bent shape, per sensor set."""

    def format(self) -> str:
        """A human-readable report (one table per segment, then the robot tip)."""
        bent = self.workspace or f"{self.samples} random shapes of about {self.bend_deg:g} deg"
        out = [f"Observability of robot {self.robot!r} (strings: whitened Jacobian at the straight shape; "
               f"bent: {bent})"]
        for s in self.segments:
            n = len(s.coefficient_names)
            cond = "inf" if not np.isfinite(s.condition) else f"{s.condition:.3g}"
            out.append("")
            out.append(f"segment {s.name}: {n} coefficients, strings give rank {s.rank}/{n}, condition {cond}")
            out.append("  singular values: " + " ".join(f"{v:.3g}" for v in s.singular_values))
            if s.unobservable:
                out.append(f"  WARNING: unobservable from the strings without the prior: {', '.join(s.unobservable)}")
                for d in s.null_directions:
                    terms = [f"{v:+.2f} {nm}" for v, nm in zip(d, s.coefficient_names) if abs(v) > 0.05]
                    out.append("    unseen direction: " + " ".join(terms))
                out.append("  add helical strings (torsion, higher modes) or strings ending mid-segment "
                           "(linear and higher modes) to observe them")
            elif s.rank < n:
                out.append("  WARNING: the strings leave a combination of modes unobservable")
            else:
                out.append("  every mode is observable from the strings")
            if s.rank_bent_min < n and s.rank == n:
                out.append(f"  note: some bent shapes lose rank (min {s.rank_bent_min})")
            out.append(f"  {'tip position std [mm]':34s} {'straight':>10s} {'bent median':>12s} {'bent max':>10s}")
            for key in s.tip_std_mm:
                med, mx = s.tip_std_mm_bent.get(key, (np.nan, np.nan))
                out.append(f"  {key:34s} {_mm(s.tip_std_mm[key]):>10s} {_mm(med):>12s} {_mm(mx):>10s}")
        out.append("")
        out.append(f"robot tip ({len(self.segments)} segment(s) and joints):")
        out.append(f"  {'tip position std [mm]':34s} {'straight':>10s} {'bent median':>12s} {'bent max':>10s}")
        for key, v in self.robot_tip_std_mm.items():
            med, mx = self.robot_tip_std_mm_bent.get(key, (np.nan, np.nan))
            out.append(f"  {key:34s} {_mm(v):>10s} {_mm(med):>12s} {_mm(mx):>10s}")
        return "\n".join(out)


def _mm(v: float) -> str:
    if not np.isfinite(v):
        return "unobs."
    return f"{v:.3f}"


def tip_std_mm(info: Array, Jp: Array) -> float:
    """``sqrt(trace(Jp info^-1 Jp^T))`` in mm (``Jp`` in m per state unit), or inf when ``info`` is
    singular along ``Jp``."""
    s = np.linalg.svd(info, compute_uv=False)
    if s.size == 0 or s[-1] <= s[0] * 1e-12:
        # singular: the tip may still be determined if Jp avoids the null space
        _, sv, Vt = np.linalg.svd(info)
        null = Vt[sv <= sv[0] * 1e-12]
        if np.abs(Jp @ null.T).max() > 1e-9 * max(np.abs(Jp).max(), 1e-300):
            return float("inf")
        P = np.linalg.pinv(info, rcond=1e-12)
    else:
        P = np.linalg.inv(info)
    return float(np.sqrt(max(np.trace(Jp @ P @ Jp.T), 0.0)) * 1e3)


def information(suite: SensorSuite, x: Array, kinds: set[str]) -> Array:
    """Fisher information ``sum H^T R^-1 H`` at ``x`` of the suite's models of the given kinds
    (``strings``, ``tendons``, ``encoders``), over the whole estimation state."""
    info = np.zeros((suite.layout.size, suite.layout.size))
    for m in suite.models:
        if m.kind in kinds:
            e = m.evaluate(x)
            Hw = e.H / e.sigma[:, None]
            info += Hw.T @ Hw
    return info


def prior_information(layout: StateLayout) -> Array:
    """The prior's information ``P0^-1`` (diagonal) over the estimation state."""
    _, P0 = layout.prior()
    out: Array = np.diag(1.0 / np.diag(P0))
    return out


def segment_tip_jacobian(seg: Segment, c: Array) -> Array:
    """Position Jacobian (3, n_c) of a segment's tip in its own base frame [m per 1/m]."""
    F, Jb = seg.frames_and_jacobians(c, [seg.length])
    out: Array = F[0, :3, :3] @ Jb[0, 3:]
    return out


def string_rank(J: Array, sigmas: Array) -> tuple[Array, int]:
    """Singular values of the whitened reading Jacobian ``J / sigma`` and its rank (``RANK_TOL``)."""
    Jw = J / sigmas[:, None]
    sv = np.asarray(np.linalg.svd(Jw, compute_uv=False), dtype=float) if Jw.size else np.zeros(0)
    smax = sv.max() if sv.size else 0.0
    return sv, int(np.sum(sv > RANK_TOL * smax)) if smax > 0 else 0


SENSOR_SETS = {
    "strings alone": ({"strings"}, False),
    "strings + tendons + encoders": ({"strings", "tendons", "encoders"}, False),
    "all sensors + prior": ({"strings", "tendons", "encoders"}, True),
}


def bent_samples(robot: Robot, samples: int, bend_deg: float, rng: np.random.Generator) -> list[Array]:
    """Random states: each segment bent by about ``bend_deg`` in a random direction, plus smaller
    higher modes and torsion; joints uniform in +-0.5 rad."""
    out = []
    for _ in range(samples):
        x = np.zeros(robot.state_size)
        for j in robot.joints:
            x[robot.slices[j.name]] = rng.uniform(-0.5, 0.5)
        for seg in robot.segments:
            c = np.zeros(seg.n_coeffs)
            kappa = np.deg2rad(bend_deg) / seg.length * rng.uniform(0.5, 1.0)
            d = rng.normal(size=2)
            d /= np.linalg.norm(d)
            col = 0
            for axis, n in enumerate(seg.modes):
                for k in range(n):
                    if axis < 2:
                        c[col] = kappa * d[axis] if k == 0 else rng.normal(scale=0.2 * kappa)
                    else:
                        c[col] = rng.normal(scale=0.05 * kappa)
                    col += 1
            x[robot.slices[seg.name]] = c
        out.append(x)
    return out


def segment_observability(seg: Segment) -> SegmentObservability:
    """SVD of the whitened string Jacobian of one segment at the straight shape."""
    c0 = np.zeros(seg.n_coeffs)
    Jw = seg.strings.jacobian(c0) / seg.strings.sigmas[:, None] if len(seg.strings) else np.zeros((0, seg.n_coeffs))
    _, s, Vt = np.linalg.svd(Jw) if Jw.size else (None, np.zeros(0), np.eye(seg.n_coeffs))
    sv = np.zeros(seg.n_coeffs)
    sv[: len(s)] = s
    smax = sv.max() if sv.size else 0.0
    rank = int(np.sum(sv > RANK_TOL * smax)) if smax > 0 else 0
    null = Vt[rank:] if Vt.shape[0] == seg.n_coeffs else np.eye(seg.n_coeffs)[rank:]
    frac = np.sum(null**2, axis=0) if len(null) else np.zeros(seg.n_coeffs)
    unobs = [nm for nm, f in zip(seg.coefficient_names, frac) if f > UNOBSERVABLE_FRACTION]
    cond = float(sv[0] / sv[-1]) if rank == seg.n_coeffs else float("inf")
    return SegmentObservability(seg.name, list(seg.coefficient_names), sv, rank, cond, unobs, list(null))


def analyze_robot(robot: Robot, samples: int = 20, seed: int = 0, bend_deg: float = 60.0,
                  states: list[Array] | None = None, workspace: str = "") -> ObservabilityReport:
    """Observability report of every segment and of the robot's tip (see module docstring).

    The bent shapes are ``samples`` random ones (:func:`bent_samples`, ``seed``, ``bend_deg``), or
    the given robot ``states`` (``workspace`` then says what they are).
    """
    if samples < 0:
        raise ValueError("samples must be >= 0")
    layout = StateLayout(robot, axial_strain=False)
    suite = SensorSuite(layout)
    Lam = prior_information(layout)
    if states is None:
        states = bent_samples(robot, samples, bend_deg, np.random.default_rng(seed))
    else:
        samples = len(states)
    x0 = robot.zero_state()

    def robot_std(x: Array) -> dict[str, float]:
        Jp = robot.tip_jacobian(x)[:3]
        return {k: tip_std_mm(information(suite, x, kinds) + (Lam if prior else 0.0), Jp)
                for k, (kinds, prior) in SENSOR_SETS.items()}

    def seg_std(seg: Segment, x: Array) -> dict[str, float]:
        sl = robot.slices[seg.name]
        Jp = segment_tip_jacobian(seg, x[sl])
        out = {}
        for k, (kinds, prior) in SENSOR_SETS.items():
            info = information(suite, x, kinds - {"encoders"})[sl, sl] + (Lam[sl, sl] if prior else 0.0)
            out[k] = tip_std_mm(info, Jp)
        return out

    segs = []
    for seg in robot.segments:
        rep = segment_observability(seg)
        sl = robot.slices[seg.name]
        rep.tip_std_mm = seg_std(seg, x0)
        bent = [seg_std(seg, x) for x in states]
        rep.tip_std_mm_bent = {k: (float(np.median([b[k] for b in bent])), float(np.max([b[k] for b in bent])))
                               for k in SENSOR_SETS} if bent else {}
        ranks = [string_rank(seg.strings.jacobian(x[sl]), seg.strings.sigmas)[1] for x in states] \
            if len(seg.strings) else [0 for _ in states]
        rep.rank_bent_min = min(ranks) if ranks else rep.rank
        segs.append(rep)
    bent_r = [robot_std(x) for x in states]
    return ObservabilityReport(
        robot.name, segs, robot_std(x0),
        {k: (float(np.median([b[k] for b in bent_r])), float(np.max([b[k] for b in bent_r]))) for k in SENSOR_SETS}
        if bent_r else {},
        samples, bend_deg, workspace, {k: [b[k] for b in bent_r] for k in SENSOR_SETS})
