"""A mechanics prior over the modal coefficients, learnt from the robot's own Cosserat rod
(``iscr-fusion prior``; ``docs/prior.md``).

1. **Loads** are drawn from an :class:`Envelope`: per sample a random mix of a tip force, a tip
   moment, a distributed load on each segment, point forces and moments at uniform random arc
   lengths and tendon tensions (uniform in ``[0, 1]`` of the tension unit), each in natural units
   of the segment it acts on (``EI / L^2`` N, ``EI / L`` N m, ``EI / L^3`` N/m, ``EI / (r L)`` N)
   with isotropic random directions.  One overall scale per sample is chosen from a linear probe
   (the load at 1e-3 of its unit solved, its lateral tip deflection scaled up) so that the
   *linear* lateral tip deflection is uniform in ``[0, deflection] x`` the robot's length; the
   rod's own stiffening makes the reached deflection somewhat smaller (reported).
2. **Shapes**: each load is solved by :class:`~iscr_fusion.simulation.loads.LoadedRod`; samples
   whose shooting did not converge are dropped (counted).
3. **Fit**: each segment's body curvature ``u(s)`` (the material frames' rate, so the twist is
   fitted too) is fitted by least squares (trapezoid weights over the RK4 nodes) with the rich
   Chebyshev basis ``modes``: ``c = argmin int |u(s) - B(s) c|^2 ds``.
4. **Gaussian**: the coefficient vector of all segments (chain order) has sample mean ``mu`` and
   covariance ``C`` (with an absolute variance floor :data:`VARIANCE_FLOOR` on the diagonal:
   modes the loads never excite keep a little variance); the estimators take the zero-mean
   Gaussian with the second moment ``S = C + mu mu^T`` (:meth:`ShapePrior.second_moment`).
   The Monte-Carlo error of ``C`` is stated as the bootstrap standard error of ``|C|_F`` relative
   to ``|C|_F`` and of the prior's tip-position std.
5. **Discrepancy**: what the basis misses of each simulated rod: the tip error
   ``e = [p_rod - p(c); log(R_rod R(c)^T)]`` (second moment, 6x6), the backbone's position error
   at :data:`BACKBONE_POINTS` points per segment (second moment, 3x3 each) and each string's reading
   residual ``z_rod - z(c)`` after the mean axial strain (a common offset per segment, which the
   strain state absorbs) is removed (RMS per string) -- added by the estimators to the tip and
   backbone covariances and to the readings' noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._typing import Array
from ..errors import IscrFusionError
from ..kinematics.basis import curvature_basis
from ..kinematics.lie import so3_log
from ..kinematics.robot import Robot
from ..parallel import Engine, run_tasks
from .cosserat import path_lengths, stiffness
from .loads import LoadedRod, Loads

VARIANCE_FLOOR = 0.05**2
"""Absolute variance floor [1/m^2] added to every coefficient's prior variance."""
TIP_FLOOR = (1e-5, 1e-4)
"""Discrepancy floor: std of the tip position [m] and rotation [rad]."""
PROBE = 1e-3
"""Load fraction of the linear probe that sets each sample's scale."""
BACKBONE_POINTS = 11
"""Points per segment (evenly spaced, both ends) of the backbone's discrepancy."""
CHUNK = 32
"""Samples solved together (one task of ``--jobs``)."""
BOOTSTRAP = 200
"""Bootstrap resamples of the Monte-Carlo error."""
ENVELOPE_KEYS = {"deflection", "tip_force", "tip_moment", "distributed", "point_forces", "point_moments",
                 "tendons", "max_points"}


class PriorError(IscrFusionError):
    """A load envelope or a prior request is invalid."""


@dataclass(frozen=True)
class Envelope:
    """The loads a prior is learnt from (``--loads`` YAML, ``docs/prior.md``).

    deflection : largest linear lateral tip deflection, a fraction of the robot's length (0, 1].
    tip_force, tip_moment, distributed, point_forces, point_moments, tendons : weight of each kind
        in the random mix (0 leaves it out; a sample's weights are these times uniform [0, 1]).
    max_points : point forces (and moments) per sample, a uniform count in ``[0, max_points]``.
    """

    deflection: float = 0.5
    tip_force: float = 1.0
    tip_moment: float = 1.0
    distributed: float = 1.0
    point_forces: float = 1.0
    point_moments: float = 0.0
    tendons: float = 1.0
    max_points: int = 2

    @classmethod
    def from_mapping(cls, d: Any, where: str = "loads") -> Envelope:
        """An envelope from a YAML mapping (every key optional); ``PriorError`` naming a bad key."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise PriorError(f"{where}: must be a mapping of {', '.join(sorted(ENVELOPE_KEYS))}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k not in ENVELOPE_KEYS:
                raise PriorError(f"{where}.{k}: unknown key (allowed: {', '.join(sorted(ENVELOPE_KEYS))})")
            if k == "max_points":
                if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 16:
                    raise PriorError(f"{where}.max_points: must be an integer in [0, 16], got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0 or v > 1e6:
                raise PriorError(f"{where}.{k}: must be a number in [0, 1e6], got {v!r}")
            kw[k] = v
        env = cls(**kw)
        if not 0 < env.deflection <= 1:
            raise PriorError(f"{where}.deflection: must be in (0, 1] (a fraction of the robot's length), "
                             f"got {env.deflection!r}")
        if env.weights().sum() <= 0:
            raise PriorError(f"{where}: every load kind has weight 0")
        return env

    def weights(self) -> Array:
        """Weights of (tip force, tip moment, distributed, point forces, point moments, tendons)."""
        return np.array([self.tip_force, self.tip_moment, self.distributed, self.point_forces * (self.max_points > 0),
                         self.point_moments * (self.max_points > 0), self.tendons], dtype=float)

    def to_dict(self) -> dict[str, float | int]:
        """The envelope as the ``prior.envelope`` mapping of a description."""
        return {"deflection": self.deflection, "tip_force": self.tip_force, "tip_moment": self.tip_moment,
                "distributed": self.distributed, "point_forces": self.point_forces,
                "point_moments": self.point_moments, "tendons": self.tendons, "max_points": self.max_points}


def robot_length(robot: Robot) -> float:
    """Total backbone length of the segments [m] (what ``deflection`` is a fraction of)."""
    return float(sum(s.length for s in robot.segments))


def _directions(rng: np.random.Generator, shape: tuple[int, ...]) -> Array:
    v = rng.normal(size=shape + (3,))
    out: Array = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    return out


def draw_loads(robot: Robot, envelope: Envelope, n: int, rng: np.random.Generator) -> Loads:
    """``n`` unscaled load shapes (module docstring, step 1), joints at zero."""
    segs = robot.segments
    S = len(segs)
    J = envelope.max_points
    loads = Loads.zeros(robot, n, J)
    EI = np.array([float(stiffness(s)[0][0]) for s in segs])
    L = np.array([s.length for s in segs])
    w = envelope.weights()[None, :] * rng.uniform(size=(n, 6))
    last = S - 1
    loads.tip_force = w[:, 0:1] * (EI[last] / L[last] ** 2) * _directions(rng, (n,))
    loads.tip_moment = w[:, 1:2] * (EI[last] / L[last]) * _directions(rng, (n,))
    loads.distributed = (w[:, 2, None, None] * (EI / L**3)[None, :, None] * rng.uniform(size=(n, S, 1))
                         * _directions(rng, (n, S)))
    if J:
        count = rng.integers(0, J + 1, size=n)
        used = np.arange(J)[None, :] < count[:, None]
        seg = rng.integers(0, S, size=(n, J))
        loads.point_segment = seg
        loads.point_s = rng.uniform(size=(n, J)) * L[seg]
        loads.point_force = (used[..., None] * w[:, 3, None, None] * (EI[seg] / L[seg] ** 2)[..., None]
                             * rng.uniform(size=(n, J, 1)) * _directions(rng, (n, J)))
        loads.point_moment = (used[..., None] * w[:, 4, None, None] * (EI[seg] / L[seg])[..., None]
                              * rng.uniform(size=(n, J, 1)) * _directions(rng, (n, J)))
    cols = []
    for k, s in enumerate(segs):
        for p in s.tendons.paths:
            r = max(float(np.linalg.norm(p.routing.offsets(np.array([0.0]))[0][0])), 1e-3)
            cols.append(EI[k] / (r * L[k]))
    if cols:
        loads.tensions = w[:, 5:6] * np.array(cols)[None, :] * rng.uniform(size=(n, len(cols)))
    return loads


def lateral_deflection(robot: Robot, tips: Array) -> Array:
    """Distance [m] of each tip position (B, 3) from the straight robot's tip axis (the line
    through the straight tip along its tangent)."""
    T0 = robot.tip(robot.zero_state())
    d = tips - T0[:3, 3]
    a = T0[:3, 2]
    out: Array = np.linalg.norm(d - (d @ a)[:, None] * a[None, :], axis=1)
    return out


@dataclass
class _Chunk:
    coeffs: Array      # (B, n_c) fitted coefficients of every segment
    tip_error: Array   # (B, 6)
    reading_res: Array  # (B, n_strings)
    backbone_error: Array  # (B, S, BACKBONE_POINTS, 3)
    deflection: Array  # (B,) reached lateral tip deflection [m]
    converged: NDArray[np.bool_]   # (B,)


def _solve_chunk(description: dict[str, Any], modes: list[tuple[int, int, int]], loads: Loads,
                 deflection: Array) -> _Chunk:
    """Scale, solve and fit one chunk of samples (steps 1-3 and 5 of the module docstring)."""
    robot = Robot.from_dict(description)
    rod = LoadedRod(robot)
    probe = rod.solve(loads.scaled(PROBE), continuation=(1.0,))
    lin = lateral_deflection(robot, probe.tip[:, :3, 3]) / PROBE
    scale = deflection / np.maximum(lin, 1e-12)
    sol = rod.solve(loads.scaled(scale))
    rich = rich_robot(robot, modes)
    coeffs = fit_coefficients(rich, sol.s, sol.u)
    Tc = rich.tip(coeffs_to_state(rich, coeffs))
    e = np.concatenate([sol.tip[:, :3, 3] - Tc[:, :3, 3],
                        so3_log(sol.tip[:, :3, :3] @ np.swapaxes(Tc[:, :3, :3], -1, -2))], axis=1)
    res = reading_residuals(rich, sol.s, sol.u, sol.v, coeffs)
    S = len(robot.segments)
    Fm = rich.backbone(coeffs_to_state(rich, coeffs), BACKBONE_POINTS).reshape(len(coeffs), S, BACKBONE_POINTS, 4, 4)
    Fr = np.stack([f[:, np.rint(np.linspace(0, f.shape[1] - 1, BACKBONE_POINTS)).astype(int)] for f in sol.frames],
                  axis=1)
    be = Fr[..., :3, 3] - Fm[..., :3, 3]
    conv = (np.asarray(probe.converged, dtype=bool) & np.asarray(sol.converged, dtype=bool)
            & np.isfinite(coeffs).all(axis=1) & np.isfinite(e).all(axis=1))
    conv &= np.isfinite(be).all(axis=(1, 2, 3))
    return _Chunk(coeffs, e, res, be, lateral_deflection(robot, sol.tip[:, :3, 3]), conv)


def rich_robot(robot: Robot, modes: list[tuple[int, int, int]]) -> Robot:
    """The robot with each segment's ``modes`` replaced (every other field as described)."""
    d = dict(robot.description)
    chain = []
    k = 0
    for e in d["chain"]:
        e = dict(e)
        if e["type"] == "continuum":
            e["modes"] = list(modes[k])
            k += 1
        chain.append(e)
    d["chain"] = chain
    d.pop("prior", None)
    return Robot.from_dict(d)


def coeffs_to_state(robot: Robot, coeffs: Array) -> Array:
    """Robot states (B, n) with joints at zero and the segments' coefficients ``coeffs`` (B, n_c)."""
    x = np.zeros((len(coeffs), robot.state_size))
    col = 0
    for seg in robot.segments:
        x[:, robot.slices[seg.name]] = coeffs[:, col:col + seg.n_coeffs]
        col += seg.n_coeffs
    return x


def fit_coefficients(robot: Robot, s_nodes: list[Array], u: list[Array]) -> Array:
    """Least-squares coefficients (B, n_c) of body curvatures ``u`` (per segment (B, K, 3) at the
    nodes ``s``) in each segment's basis, trapezoid-weighted in ``s``."""
    out = []
    for seg, s, us in zip(robot.segments, s_nodes, u):
        w = np.zeros(len(s))
        w[1:] += 0.5 * np.diff(s)
        w[:-1] += 0.5 * np.diff(s)
        B = curvature_basis(s, seg.length, seg.modes)  # (K, 3, n)
        A = (np.sqrt(w)[:, None, None] * B).reshape(-1, seg.n_coeffs)
        y = (np.sqrt(w)[None, :, None] * us).reshape(len(us), -1)
        c, *_ = np.linalg.lstsq(A, y.T, rcond=None)
        out.append(c.T)
    return np.concatenate(out, axis=1)


def reading_residuals(robot: Robot, s_nodes: list[Array], u: list[Array], v: list[Array], coeffs: Array) -> Array:
    """String reading residuals ``z_rod - z(c)`` (B, n_strings), each segment's mean (the axial
    strain's common offset) removed."""
    out = []
    col = 0
    for seg, s, us, vs in zip(robot.segments, s_nodes, u, v):
        c = coeffs[:, col:col + seg.n_coeffs]
        col += seg.n_coeffs
        if not len(seg.strings):
            continue
        straight = np.zeros((1, len(s), 3))
        e3 = np.broadcast_to([0.0, 0.0, 1.0], straight.shape)
        z = path_lengths(seg, "strings", s, us, vs) - path_lengths(seg, "strings", s, straight, e3)
        zc = np.stack([seg.string_readings(ci) for ci in c])
        r = z - zc
        out.append(r - r.mean(axis=1, keepdims=True))
    return np.concatenate(out, axis=1) if out else np.zeros((len(coeffs), 0))


@dataclass
class ShapePrior:
    """A learnt prior (module docstring): what the description's ``prior:`` section holds."""

    modes: dict[str, tuple[int, int, int]]
    mean: Array
    cov: Array
    tip_discrepancy: Array
    string_discrepancy: dict[str, float]
    backbone_discrepancy: Array  # (S, BACKBONE_POINTS, 3, 3) [m^2]
    samples: int
    dropped: int
    seed: int
    envelope: Envelope
    mc_cov_rel_error: float
    mc_tip_std_rel_error: float
    deflection_reached: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_section(self) -> dict[str, Any]:
        """The ``prior:`` mapping of a description (plain numbers and lists)."""
        return {
            "modes": {k: list(v) for k, v in self.modes.items()},
            "samples": int(self.samples), "dropped": int(self.dropped), "seed": int(self.seed),
            "envelope": self.envelope.to_dict(),
            "mc_error": {"covariance": float(self.mc_cov_rel_error), "tip_std": float(self.mc_tip_std_rel_error)},
            "mean": [float(x) for x in self.mean],
            "covariance": [[float(x) for x in row] for row in self.cov],
            "discrepancy": {"tip": [[float(x) for x in row] for row in self.tip_discrepancy],
                            "strings": {k: float(v) for k, v in self.string_discrepancy.items()},
                            "backbone": {k: [[[float(x) for x in r] for r in m] for m in self.backbone_discrepancy[i]]
                                         for i, k in enumerate(self.modes)}},
        }


def learn_prior(robot: Robot, envelope: Envelope | None = None, samples: int = 200, seed: int = 0,
                modes: list[tuple[int, int, int]] | None = None, jobs: int = 1,
                progress: Callable[[int, int], None] | None = None, engine: Engine | None = None) -> ShapePrior:
    """Learn the mechanics prior of ``robot`` (module docstring).

    Parameters
    ----------
    envelope : the loads (default :class:`Envelope`).  samples : simulated rods.  seed : of the
        loads (the result is the same for any ``jobs``).  modes : the rich basis per segment
        (default: each segment's modes plus ``[3, 3, 2]``).  jobs : local worker processes (a
        local Dask cluster) when ``engine`` is not given.  engine : where the chunks of rods are
        solved (:mod:`iscr_fusion.parallel`: in this process, a local cluster or ``--cluster``).
    progress : called with (samples done, samples).
    """
    env = envelope or Envelope()
    if not robot.segments:
        raise PriorError("the robot has no continuum segment")
    modes = modes or [(s.modes[0] + 3, s.modes[1] + 3, s.modes[2] + 2) for s in robot.segments]
    if len(modes) != len(robot.segments):
        raise PriorError(f"--modes needs one basis per segment ({len(robot.segments)}), got {len(modes)}")
    rng = np.random.default_rng(seed)
    loads = draw_loads(robot, env, samples, rng)
    target = rng.uniform(size=samples) * env.deflection * robot_length(robot)
    desc = dict(robot.description)
    desc.pop("prior", None)
    tasks = [(a, min(samples, a + CHUNK)) for a in range(0, samples, CHUNK)]
    done = [0]

    def solved(i: int, part: _Chunk) -> None:
        done[0] += tasks[i][1] - tasks[i][0]
        if progress:
            progress(done[0], samples)

    where = engine if engine is not None else Engine(jobs=jobs if len(tasks) > 1 else 1)
    parts: list[_Chunk] = run_tasks(_solve_chunk, [(desc, modes, loads.take(slice(a, b)), target[a:b])
                                                   for a, b in tasks], where, solved, "prior")
    conv: NDArray[np.bool_] = np.concatenate([p.converged for p in parts])
    C = np.concatenate([p.coeffs for p in parts])[conv]
    E = np.concatenate([p.tip_error for p in parts])[conv]
    Rr = np.concatenate([p.reading_res for p in parts])[conv]
    Be = np.concatenate([p.backbone_error for p in parts])[conv]
    defl = np.concatenate([p.deflection for p in parts])[conv]
    if len(C) < 10:
        raise PriorError(f"only {len(C)} of {samples} simulated rods converged: too few for a prior")
    rich = rich_robot(robot, modes)
    mean = C.mean(axis=0)
    cov = np.cov(C, rowvar=False) + VARIANCE_FLOOR * np.eye(C.shape[1])
    tip_d = E.T @ E / len(E) + np.diag([TIP_FLOOR[0] ** 2] * 3 + [TIP_FLOOR[1] ** 2] * 3)
    names = rich.string_names
    sd = {nm: float(np.sqrt(np.mean(Rr[:, i] ** 2))) for i, nm in enumerate(names)}
    rel_c, rel_t = mc_errors(rich, C, np.random.default_rng(seed + 1))
    L = robot_length(robot)
    bb = np.einsum("bski,bskj->skij", Be, Be) / len(Be) + TIP_FLOOR[0] ** 2 * np.eye(3)
    return ShapePrior({s.name: m for s, m in zip(robot.segments, modes)}, mean, 0.5 * (cov + cov.T), tip_d, sd, bb,
                      len(C), int((~conv).sum()), seed, env, rel_c, rel_t,
                      (float(np.median(defl) / L), float(np.percentile(defl, 90) / L), float(defl.max() / L)))


def tip_std(robot: Robot, cov: Array) -> float:
    """RMS tip-position std [m] of the straight robot under the coefficient covariance ``cov``."""
    _, J = robot.tip_and_jacobian(robot.zero_state())
    cols = np.concatenate([np.arange(robot.state_size)[robot.slices[s.name]] for s in robot.segments])
    Jc = J[:3, cols]
    return float(np.sqrt(np.trace(Jc @ cov @ Jc.T) / 3.0))


def mc_errors(robot: Robot, C: Array, rng: np.random.Generator) -> tuple[float, float]:
    """Bootstrap standard errors of ``|cov|_F`` and of :func:`tip_std`, relative to their values."""
    n = len(C)
    base = np.cov(C, rowvar=False)
    f0, t0 = np.linalg.norm(base), tip_std(robot, base)
    fs, ts = [], []
    for _ in range(BOOTSTRAP):
        b = np.cov(C[rng.integers(0, n, size=n)], rowvar=False)
        fs.append(np.linalg.norm(b))
        ts.append(tip_std(robot, b))
    return float(np.std(fs) / f0), float(np.std(ts) / max(t0, 1e-300))
