"""The ISCR robot model: revolute joints and continuum segments in one chain.

State layout (``datasets/README.md`` section 2): the revolute angles [rad] and every segment's modal
coefficients [1/m], in chain order.  Names: the joint name, and ``<segment>/c<axis><k>``.

Tip Jacobian (``datasets/README.md`` section 4): rows ``dp_tip/dx`` (base frame, 3) then ``dtheta/dx``
(3) with ``R_true = exp(hat(dtheta)) R_est``.  From the spatial twist ``zeta = [w_s; v_s]``
of a perturbation, ``dtheta = w_s`` and ``dp = v_s + w_s x p``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import Array, IntArray
from ..conventions import DEFAULT_TOPICS, POINTS_PER_SEGMENT
from .description import (
    DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA,
    DEFAULT_JOINT_PRIOR_SIGMA,
    DEFAULT_JOINT_PROCESS_SIGMA,
    RobotDescriptionError,
    load_yaml,
    validate_description,
)
from .lie import hat, pose_from_xyzrpy
from .magnus import frames_on_grid, stacked_tips
from .routing import PathSpec, Routing
from .segment import Segment, per_coefficient

DEFAULT_ENCODER_SIGMA = 5e-4
"""Encoder noise std [rad] of a :class:`Revolute` built in code without one."""


@dataclass(eq=False)
class Revolute:
    """A revolute joint: ``T = origin . exp(hat([axis theta; 0]))``.

    encoder_sigma [rad], process_sigma [rad/sqrt(s)], prior_sigma [rad].
    """

    name: str
    axis: Array
    origin: Array = field(default_factory=lambda: np.eye(4))
    encoder_sigma: float = DEFAULT_ENCODER_SIGMA
    process_sigma: float = DEFAULT_JOINT_PROCESS_SIGMA
    prior_sigma: float = DEFAULT_JOINT_PRIOR_SIGMA

    n_states = 1

    def __post_init__(self) -> None:
        self.axis = np.asarray(self.axis, dtype=float)
        self._K = hat(self.axis)
        self._K2 = self._K @ self._K
        self.body_jacobian = np.concatenate([self.axis, np.zeros(3)])[:, None]

    def local(self, theta: float | Array) -> Array:
        """Transform from the previous element's end to this joint's output frame, (..., 4, 4)
        for angles of shape (...).

        Rodrigues: ``exp(theta hat(a)) = I + sin(theta) K + (1 - cos(theta)) K^2`` for a unit axis.
        """
        th = np.asarray(theta, dtype=float)[..., None, None]
        T = np.zeros(th.shape[:-2] + (4, 4))
        T[..., :3, :3] = np.eye(3) + np.sin(th) * self._K + (1.0 - np.cos(th)) * self._K2
        T[..., 3, 3] = 1.0
        out: Array = self.origin @ T
        return out


def _path_spec(p: dict[str, Any], length: float, discrepancy: float = 0.0) -> PathSpec:
    """A path of the description; ``discrepancy`` [m] (a mechanics prior's reading residual) adds
    in quadrature to its ``sigma``."""
    t = p.get("table", {})
    routing = Routing(p["routing"], radius=p.get("radius", 0.0), phase=np.deg2rad(p.get("phase_deg", 0.0)),
                      turns=p.get("turns", 0.0), segment_length=length,
                      table_s=tuple(t.get("s", ())), table_rx=tuple(t.get("rx", ())), table_ry=tuple(t.get("ry", ())))
    sigma = float(np.hypot(p["sigma"], discrepancy)) if discrepancy else p["sigma"]
    return PathSpec(p["name"], routing, p["end"], sigma, p.get("bias_sigma"))


@dataclass(frozen=True)
class ShapePriorModel:
    """A mechanics prior over the segments' coefficients (``docs/prior.md``).

    ``cols`` (n_c,) : the coefficients' indices in the robot state; ``second_moment`` (n_c, n_c)
    [1/m^2] : ``C + mu mu^T`` of the learnt mean ``mu`` and covariance ``C``, the covariance of the
    zero-mean Gaussian the estimators take; ``tip`` (6, 6) : the tip's model-discrepancy covariance
    (position [m^2], rotation [rad^2]).
    """

    cols: IntArray
    mean: Array
    cov: Array
    second_moment: Array
    tip: Array

    @classmethod
    def of(cls, robot: Robot) -> ShapePriorModel:
        """The prior of ``robot.description["prior"]`` (validated)."""
        p = robot.description["prior"]
        cols = np.concatenate([np.arange(robot.state_size)[robot.slices[s.name]] for s in robot.segments])
        mu = np.asarray(p["mean"], dtype=float)
        C = np.asarray(p["covariance"], dtype=float)
        S = C + np.outer(mu, mu)
        return cls(cols.astype(np.int64), mu, C, 0.5 * (S + S.T), np.asarray(p["discrepancy"]["tip"], dtype=float))


class Robot:
    """A chain of :class:`Revolute` joints and :class:`~iscr_fusion.kinematics.segment.Segment` s.

    Build with :meth:`from_yaml` or :meth:`from_dict`.
    """

    def __init__(self, name: str, elements: list[Revolute | Segment], base_frame: str = "base",
                 topics: dict[str, str] | None = None, description: dict[str, Any] | None = None) -> None:
        self.name = name
        self.base_frame = base_frame
        self.elements = list(elements)
        self.topics = dict(DEFAULT_TOPICS) | dict(topics or {})
        self.description = description or {}
        self.slices: dict[str, slice] = {}
        names: list[str] = []
        i = 0
        for e in self.elements:
            n = e.n_states if isinstance(e, Revolute) else e.n_coeffs
            self.slices[e.name] = slice(i, i + n)
            names += [e.name] if isinstance(e, Revolute) else e.coefficient_names
            i += n
        self.state_size = i
        self.state_names = names
        self.segments = [e for e in self.elements if isinstance(e, Segment)]
        self.joints = [e for e in self.elements if isinstance(e, Revolute)]
        self.string_names = [n for s in self.segments for n in s.strings.names]
        """Every string of every segment, in description (chain) order."""
        self.tendon_names = [n for s in self.segments for n in s.tendons.names]
        """Every tendon of every segment, in description (chain) order."""
        self.joint_names = [j.name for j in self.joints]
        """Every revolute joint, in chain order."""
        self.shape_prior = ShapePriorModel.of(self) if "prior" in self.description else None
        """The learnt mechanics prior (the description's ``prior:`` section), or None."""
        self.tip_discrepancy = self.shape_prior.tip if self.shape_prior is not None else np.zeros((6, 6))
        """6x6 model-discrepancy covariance added to every tip covariance (zero without a prior)."""
        self._backbone_d: dict[int, Array] = {}
        self._stack = self._tip_stack()
        self._chain_data = self._chain_arrays()
        self._n_max = max((seg.n_coeffs for seg in self.segments), default=0)

    def backbone_discrepancy(self, points_per_segment: int = POINTS_PER_SEGMENT) -> Array:
        """(N, 3, 3) model-discrepancy covariances [m^2] of the backbone points (``points_per_segment``
        evenly spaced per segment, both ends): a mechanics prior's, interpolated linearly in
        ``s / L`` between its points; zero without one."""
        out = self._backbone_d.get(points_per_segment)
        if out is None:
            S = len(self.segments)
            out = np.zeros((S, points_per_segment, 3, 3))
            given = self.description.get("prior", {}).get("discrepancy", {}).get("backbone", {})
            f = np.linspace(0.0, 1.0, points_per_segment)
            for i, seg in enumerate(self.segments):
                if seg.name in given:
                    m = np.asarray(given[seg.name], dtype=float)
                    g = np.linspace(0.0, 1.0, len(m))
                    out[i] = np.stack([np.interp(f, g, m[:, a, b]) for a in range(3) for b in range(3)],
                                      axis=-1).reshape(points_per_segment, 3, 3)
            out = self._backbone_d[points_per_segment] = out.reshape(S * points_per_segment, 3, 3)
        return out

    @property
    def sensor_names(self) -> set[str]:
        """Every reading name the description knows: strings, tendons and revolute joints."""
        return set(self.string_names) | set(self.tendon_names) | set(self.joint_names)

    def _tip_stack(self) -> tuple[Array, Array, int] | None:
        """Bases at the Gauss nodes of every segment, stacked for :func:`stacked_tips` (order 4,
        equal step counts), or None when the segments differ."""
        segs = self.segments
        if not segs or any(s.magnus_order != 4 for s in segs) or len({s.magnus_steps for s in segs}) != 1:
            return None
        n = max(s.n_coeffs for s in segs)
        grids = [s.grid([s.length]) for s in segs]
        K = segs[0].magnus_steps
        B = np.zeros((len(segs), K, 2, 3, n))
        for i, (s, g) in enumerate(zip(segs, grids)):
            B[i, :, :, :, : s.n_coeffs] = g.nodes_basis[:K]
        h = np.stack([g.steps[:K] for g in grids])
        return B, h, n

    def _chain_arrays(self) -> tuple[IntArray, Array, Array, IntArray, IntArray]:
        """The chain for the compiled tip kernel: kind (0 revolute, 1 segment), origin, axis,
        first state index and state count of every element."""
        kinds = np.array([0 if isinstance(e, Revolute) else 1 for e in self.elements], dtype=np.int64)
        origins = np.ascontiguousarray(np.stack([e.origin for e in self.elements]) if self.elements
                                       else np.zeros((0, 4, 4)), dtype=float)
        axes = np.array([e.axis if isinstance(e, Revolute) else np.zeros(3) for e in self.elements],
                        dtype=float).reshape(-1, 3)
        starts = np.array([self.slices[e.name].start for e in self.elements], dtype=np.int64)
        sizes = np.array([self.slices[e.name].stop - self.slices[e.name].start for e in self.elements], dtype=np.int64)
        return kinds, origins, axes, starts, sizes

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Robot:
        """Build a robot from a description mapping (validated; ``RobotDescriptionError`` if invalid)."""
        v = validate_description(d)
        extra = v["prior"]["discrepancy"]["strings"] if "prior" in v else {}
        elements: list[Revolute | Segment] = []
        for e in v["chain"]:
            origin = pose_from_xyzrpy(e["origin"])
            if e["type"] == "revolute":
                elements.append(Revolute(e["name"], np.asarray(e["axis"]), origin, e["encoder_sigma"],
                                         e["process_sigma"], e["prior_sigma"]))
            else:
                L = e["length"]
                elements.append(Segment(
                    e["name"], L, tuple(e["modes"]), origin,
                    [_path_spec(p, L, extra.get(p["name"], 0.0)) for p in e["strings"]],
                    [_path_spec(p, L) for p in e["tendons"]],
                    per_coefficient(e["prior_sigma"], tuple(e["modes"])),
                    per_coefficient(e["process_sigma"], tuple(e["modes"])),
                    e["stiffness"], e["magnus_order"], e["magnus_steps"], e["quadrature_order"],
                    e.get("axial_strain_sigma"),
                    e.get("axial_strain_process_sigma", DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA), e.get("rod", {})))
        return cls(v["name"], elements, v["base_frame"], v["topics"], v)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Robot:
        """Load and validate a YAML robot description (``datasets/README.md`` section 2)."""
        try:
            return cls.from_dict(load_yaml(path))
        except RobotDescriptionError as exc:
            msg = str(exc)
            raise RobotDescriptionError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None

    # ---------------------------------------------------------------- lookup
    def segment(self, name: str) -> Segment:
        """The segment called ``name`` (``KeyError`` if none)."""
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(f"no segment named {name!r} (segments: {', '.join(s.name for s in self.segments)})")

    def element(self, name: str) -> Revolute | Segment:
        """The chain element called ``name``."""
        for e in self.elements:
            if e.name == name:
                return e
        raise KeyError(f"no element named {name!r}")

    def zero_state(self) -> Array:
        """The straight robot with every joint at 0."""
        return np.zeros(self.state_size)

    @property
    def prior_sigma(self) -> Array:
        """Prior standard deviation of every state (rad, 1/m)."""
        return np.concatenate([np.atleast_1d(e.prior_sigma) for e in self.elements])

    @property
    def process_sigma(self) -> Array:
        """Random-walk rate of every state (rad/sqrt(s), (1/m)/sqrt(s))."""
        return np.concatenate([np.atleast_1d(e.process_sigma) for e in self.elements])

    # ---------------------------------------------------------------- kinematics
    # Every method takes one state ``x`` (n,) or a batch (..., n) and returns arrays with the same
    # leading axes: the batch goes through the same numpy calls and one compiled Magnus kernel.
    def _segment_frames(self, X: Array, points_per_segment: int | None,
                        jacobian: bool) -> tuple[Array, Array | None]:
        """Every segment's frames in its base frame (B, S, Q, 4, 4) and body Jacobians (B, S, Q, 6, n_max)
        (zero-padded) for states ``X`` (B, n): at its tip (``points_per_segment`` None, Q = 1) or at
        ``points_per_segment`` points evenly spaced in arc length (the last at the tip)."""
        S = len(self.segments)
        if points_per_segment is None and self._stack is not None:
            B, h, n = self._stack
            C = np.zeros((X.shape[0], S, n))
            for i, s in enumerate(self.segments):
                C[:, i, : s.n_coeffs] = X[:, self.slices[s.name]]
            T, J = stacked_tips(B, h, C, jacobian)
            return T[:, :, None], (None if J is None else J[:, :, None])
        Q = 1 if points_per_segment is None else int(points_per_segment)
        F = np.empty((X.shape[0], S, Q, 4, 4))
        J = np.zeros((X.shape[0], S, Q, 6, self._n_max)) if jacobian else None
        for i, s in enumerate(self.segments):
            q = [s.length] if points_per_segment is None else np.linspace(0.0, s.length, Q)
            Fs, Js = frames_on_grid(s.grid(q), X[:, self.slices[s.name]], jacobian)
            F[:, i] = Fs
            if J is not None and Js is not None:
                J[:, i, :, :, : s.n_coeffs] = Js
        return F, J

    def _kinematics(self, x: Array, points_per_segment: int | None,
                    jacobian: bool) -> tuple[Array, Array | None, Array | None, Array | None]:
        """Tip frame and Jacobian, and (with ``points_per_segment``) the backbone frames and
        position Jacobians, of a state or a batch, in one pass of the compiled chain kernel."""
        from ._compiled import chain
        x = np.asarray(x, dtype=float)
        lead = x.shape[:-1]
        n = self.state_size
        X = x.reshape(-1, n)
        seg_F, seg_J = self._segment_frames(X, points_per_segment, jacobian)
        T, J, PF, PJ = chain(X, *self._chain_data, seg_F, seg_J, points_per_segment is not None)
        return (T.reshape(lead + (4, 4)), None if J is None else J.reshape(lead + (6, n)),
                None if PF is None else PF.reshape(lead + PF.shape[1:]),
                None if PJ is None else PJ.reshape(lead + PJ.shape[1:]))

    def _tip(self, x: Array, jacobian: bool) -> tuple[Array, Array | None]:
        T, J, _, _ = self._kinematics(x, None, jacobian)
        return T, J

    def _chain(self, x: Array) -> list[Array]:
        """World frame at each element's end (..., 4, 4)."""
        x = np.asarray(x, dtype=float)
        lead = x.shape[:-1]
        seg_T = self._segment_frames(x.reshape(-1, self.state_size), None, False)[0].reshape(lead + (-1, 4, 4))
        W: Array = np.eye(4)
        worlds = []
        i = 0
        for e in self.elements:
            if isinstance(e, Revolute):
                W = W @ e.local(x[..., self.slices[e.name].start])
            else:
                W = W @ e.origin @ seg_T[..., i, :, :]
                i += 1
            worlds.append(W)
        return worlds

    def tip(self, x: Array) -> Array:
        """Tip frame (end of the last element) in the base frame, 4x4 (or (..., 4, 4) for a batch)."""
        return self._tip(x, False)[0]

    def tip_and_jacobian(self, x: Array) -> tuple[Array, Array]:
        """Tip frame (4x4) and :meth:`tip_jacobian` (6, n) in one pass (batches: (..., 4, 4), (..., 6, n)).

        An element ending at world frame ``(R, p)`` with body Jacobian ``[J_w; J_v]`` moves the
        tip by ``dtheta = R J_w`` and ``dp = R J_v + (R J_w) x (p_tip - p)`` (the compiled kernel
        of :mod:`iscr_fusion.kinematics._compiled`).
        """
        T, J = self._tip(x, True)
        assert J is not None
        return T, J

    def tip_jacobian(self, x: Array) -> Array:
        """``[dp_tip/dx; dtheta/dx]`` (6, n), base frame, rotation perturbed on the left."""
        return self.tip_and_jacobian(x)[1]

    def backbone(self, x: Array, points_per_segment: int = POINTS_PER_SEGMENT) -> Array:
        """Frames evenly spaced in arc length over every segment, base to tip, (N, 4, 4) (or (..., N, 4, 4))."""
        return self.backbone_and_jacobians(x, points_per_segment, jacobian=False)[0]

    def backbone_and_jacobians(self, x: Array, points_per_segment: int = POINTS_PER_SEGMENT,
                               jacobian: bool = True) -> tuple[Array, Array | None]:
        """Backbone frames (N, 4, 4) and position Jacobians ``dp/dx`` (N, 3, n) in the base frame
        (a batch of states (..., n) gives (..., N, 4, 4) and (..., N, 3, n)).

        A point ``q`` in the frame ``W_i`` at an element's end moves, under that element's
        body perturbation ``[w; v]``, by ``R_i (v - hat(q) w)``; a point within a segment moves
        under the segment's own coefficients by ``R(s) J_v(s)`` with the body Jacobian ``J(s)``
        (the compiled chain kernel of :mod:`iscr_fusion.kinematics._compiled`).
        """
        _, _, F, Jp = self._kinematics(x, points_per_segment, jacobian)
        assert F is not None
        return F, Jp

    def tip_and_backbone(self, x: Array, points_per_segment: int = POINTS_PER_SEGMENT
                         ) -> tuple[Array, Array, Array, Array]:
        """:meth:`tip_and_jacobian` and :meth:`backbone_and_jacobians` in one pass (what propagating an
        estimate to the tip and the backbone needs): tip (..., 4, 4), tip Jacobian (..., 6, n),
        backbone frames (..., N, 4, 4), position Jacobians (..., N, 3, n)."""
        T, J, F, Jp = self._kinematics(x, points_per_segment, True)
        assert J is not None and F is not None and Jp is not None
        return T, J, F, Jp

    def joint_frames(self, x: Array) -> list[tuple[str, Array]]:
        """``(name, world frame)`` of every revolute joint's output frame."""
        worlds = self._chain(x)
        return [(e.name, W) for e, W in zip(self.elements, worlds) if isinstance(e, Revolute)]

    def segment_bases(self, x: Array) -> list[Array]:
        """World frame at the base of every segment (after its origin)."""
        worlds = self._chain(x)
        out = []
        prev = np.eye(4)
        for e, W in zip(self.elements, worlds):
            if isinstance(e, Segment):
                out.append(prev @ e.origin)
            prev = W
        return out

    # ---------------------------------------------------------------- text
    def summary(self) -> str:
        """A human-readable description of the chain and the state layout."""
        lines = [f"robot {self.name!r}: {len(self.joints)} revolute joint(s), {len(self.segments)} segment(s), "
                 f"state size {self.state_size}, base frame {self.base_frame!r}",
                 f"  topics: strings {self.topics['strings']}, joints {self.topics['joints']}"]
        for e in self.elements:
            sl = self.slices[e.name]
            if isinstance(e, Revolute):
                lines.append(f"  [{sl.start}] revolute {e.name}: axis {np.round(e.axis, 3).tolist()}, "
                             f"encoder sigma {e.encoder_sigma:g} rad")
            else:
                strain = "" if e.axial_strain_sigma is None else (
                    f", axial strain estimated (prior std {e.axial_strain_sigma:g}, "
                    f"random walk {e.axial_strain_process_sigma:g}/sqrt(s))")
                lines.append(f"  [{sl.start}:{sl.stop}] continuum {e.name}: L = {e.length:g} m, modes {list(e.modes)}, "
                             f"{len(e.strings)} string(s), {len(e.tendons)} tendon(s){strain}")
                for kind, ps in (("string", e.strings), ("tendon", e.tendons)):
                    for p in ps.paths:
                        r = p.routing
                        geo = "table" if r.kind == "table" else (
                            f"r = {r.radius * 1e3:g} mm, phase {np.rad2deg(r.phase):g} deg"
                            + (f", {r.turns:g} turns" if r.kind == "helical" else ""))
                        lines.append(f"      {kind} {p.name}: {r.kind}, {geo}, end {p.end:g} m, sigma {p.sigma:g} m")
        return "\n".join(lines)
