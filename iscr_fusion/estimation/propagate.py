"""Uncertainty of the tip and the backbone from a state covariance (first order, or unscented).

``tip_cov = J P_q J^T + D`` with ``J = robot.tip_jacobian(q)`` (rows ``dp/dq``, then ``dtheta/dq``;
``datasets/README.md`` section 4), ``P_q`` the robot-state block of the estimation
covariance and ``D = robot.tip_discrepancy`` the model discrepancy of a mechanics prior (what its
basis misses of the simulated rods, ``docs/prior.md``; zero without one).
A backbone point's 3x3 position covariance is ``J_p P_q J_p^T + D_p`` with ``J_p = dp/dq`` and
``D_p = robot.backbone_discrepancy(...)`` the prior's discrepancy at that point.

Axial strain
------------
A segment whose mean axial strain ``eps`` is in the estimation state (``axial_strain_sigma``) is the
modal segment stretched by ``1 + eps`` about its base: its points move by ``eps (p(s) - p(0))``
and everything after it by ``eps`` times its chord ``p(L) - p(0)``; rotations are unchanged.  The
estimates (means) include it, and the Jacobians carry the columns ``dp/deps`` (their own change with
``q``, of relative order ``eps``, is left out), so ``[J, G] P [J, G]^T`` over ``[q, eps]``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from .._typing import Array
from ..conventions import POINTS_PER_SEGMENT
from ..kinematics.robot import Robot
from .types import Estimate, RunResult


def symmetrize(P: Array) -> Array:
    """``(P + P^T) / 2`` over the last two axes."""
    out: Array = 0.5 * (P + np.swapaxes(P, -1, -2))
    return out


StrainColumns = Sequence[tuple[int, int]]
"""Per estimated axial strain: (position of its segment in ``robot.segments``, its index in the
estimation state)."""


def strain_columns(robot: Robot, names: Sequence[str]) -> list[tuple[int, int]]:
    """The :data:`StrainColumns` of an estimation state with state names ``names`` (``seg/strain``)."""
    pos = {seg.name: k for k, seg in enumerate(robot.segments)}
    return [(pos[nm[: -len("/strain")]], i) for i, nm in enumerate(names)
            if nm.endswith("/strain") and nm[: -len("/strain")] in pos]


def stretch_jacobians(robot: Robot, F: Array, segments: Sequence[int]) -> tuple[Array, Array]:
    """``dp/deps`` of the tip (B, 3, E) and of the backbone points (B, N, 3, E) for the strains of
    ``segments`` (positions in ``robot.segments``), from unstretched backbone frames ``F``
    (B, N, 4, 4), ``N = Q S`` with ``Q >= 2`` points per segment from its base to its end."""
    B, N = F.shape[:2]
    S = len(robot.segments)
    Q = N // S
    p = F[..., :3, 3].reshape(B, S, Q, 3)
    start = p[:, :, 0]
    chord = p[:, :, -1] - start  # (B, S, 3)
    Gt = np.zeros((B, 3, len(segments)))
    Gb = np.zeros((B, S, Q, 3, len(segments)))
    for e, j in enumerate(segments):
        Gt[:, :, e] = chord[:, j]
        Gb[:, j, :, :, e] = p[:, j] - start[:, j, None]
        Gb[:, j + 1:, :, :, e] = chord[:, j, None, None, :]
    return Gt, Gb.reshape(B, N, 3, len(segments))


def stretched_frames(robot: Robot, q: Array, eps: Array, segments: Sequence[int],
                     points_per_segment: int = POINTS_PER_SEGMENT) -> Array:
    """Backbone frames (N, 4, 4) of ``q`` with the segments ``segments`` stretched by ``eps``
    (module docstring), without covariances; ``points_per_segment >= 2``."""
    _check_points(points_per_segment)
    F = robot.backbone(q, points_per_segment)
    _, Gb = stretch_jacobians(robot, F[None], segments)
    F[:, :3, 3] += Gb[0] @ np.asarray(eps, dtype=float)
    return F


def _check_points(points_per_segment: int) -> None:
    if points_per_segment < 2:
        raise ValueError(f"the axial strains stretch the backbone from both ends of every segment: "
                         f"points_per_segment must be >= 2, got {points_per_segment}")


def _stretched(robot: Robot, X: Array, P: Array, n_q: int, strain: StrainColumns, T: Array, J: Array,
               F: Array, Jp: Array) -> tuple[Array, Array, Array, Array, Array]:
    """Means and Jacobians over ``[q, eps]`` with the strains of ``strain`` (module docstring):
    the stretched tip and backbone, ``[J, G]``, ``[J_p, G_p]`` and the covariance ``P`` over
    ``[q, eps]`` (B, n_q + E, n_q + E)."""
    idx = np.array(list(range(n_q)) + [i for _, i in strain], dtype=int)
    eps = X[:, [i for _, i in strain]]
    Gt, Gb = stretch_jacobians(robot, F, [j for j, _ in strain])
    T = T.copy()
    T[:, :3, 3] += np.einsum("bie,be->bi", Gt, eps)
    F = F.copy()
    F[..., :3, 3] += np.einsum("bnie,be->bni", Gb, eps)
    Ja = np.concatenate([J, np.concatenate([Gt, np.zeros_like(Gt)], axis=1)], axis=-1)
    Jpa = np.concatenate([Jp, Gb], axis=-1)
    return T, F, Ja, Jpa, P[:, idx][:, :, idx]


def tip_with_covariance(robot: Robot, q: Array, P_q: Array) -> tuple[Array, Array]:
    """Tip pose (4x4) and its 6x6 covariance over (x, y, z, rot x, rot y, rot z), base frame."""
    T, J = robot.tip_and_jacobian(q)
    return T, symmetrize(J @ P_q @ J.T) + robot.tip_discrepancy


def stretched_tip_with_covariance(robot: Robot, x: Array, P: Array, n_q: int,
                                  strain: StrainColumns) -> tuple[Array, Array]:
    """Tip pose and 6x6 covariance of an estimation state ``x``, ``P`` whose segments are stretched by
    the strains ``strain`` (module docstring): ``[J, G] P [J, G]^T`` over ``[q, eps]``."""
    q = np.asarray(x[:n_q], dtype=float)
    T, J = robot.tip_and_jacobian(q)
    Gt, _ = stretch_jacobians(robot, robot.backbone(q, 2)[None], [j for j, _ in strain])
    idx = list(range(n_q)) + [i for _, i in strain]
    T = T.copy()
    T[:3, 3] += Gt[0] @ np.asarray(x)[idx[n_q:]]
    Ja = np.hstack([J, np.vstack([Gt[0], np.zeros_like(Gt[0])])])
    return T, symmetrize(Ja @ np.asarray(P)[np.ix_(idx, idx)] @ Ja.T) + robot.tip_discrepancy


def backbone_with_covariance(robot: Robot, q: Array, P_q: Array,
                             points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) and 3x3 position covariances (N, 3, 3) in the base frame."""
    F, Jp = robot.backbone_and_jacobians(q, points_per_segment)
    assert Jp is not None
    return F, symmetrize(Jp @ P_q @ np.swapaxes(Jp, -1, -2)) + robot.backbone_discrepancy(points_per_segment)


PROPAGATE_CHUNK = 256
"""States propagated to the tip and the backbone in one batched kinematics call."""


def propagate(robot: Robot, t_ns: Sequence[int], means: Sequence[Array] | Array, covs: Sequence[Array] | Array,
              n_q: int, points_per_segment: int = POINTS_PER_SEGMENT, propagation: str = "linear",
              strain: StrainColumns = ()) -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances of a batch of estimates: ``linear``
    in one batched kinematics call (``J P_q J^T`` for all of them at once), ``unscented`` by
    :func:`propagate_state` for each; with the axial strains ``strain`` (module docstring)."""
    if not len(t_ns):
        return []
    X = np.asarray(means, dtype=float)
    P = np.asarray(covs, dtype=float)
    q, Pq = X[:, :n_q], P[:, :n_q, :n_q]
    if propagation != "linear":
        return [Estimate(int(t), X[k], P[k], *propagate_state(robot, q[k], Pq[k], points_per_segment, propagation,
                                                              strain_part(X[k], P[k], n_q, strain)), tuple(strain))
                for k, t in enumerate(t_ns)]
    T, J, F, Jp = robot.tip_and_backbone(q, points_per_segment)
    if strain:
        _check_points(points_per_segment)
        T, F, J, Jp, Pq = _stretched(robot, X, P, n_q, strain, T, J, F, Jp)
    C = symmetrize(J @ Pq @ np.swapaxes(J, -1, -2)) + robot.tip_discrepancy
    B, N = Jp.shape[:2]
    JpP = (Jp.reshape(B, N * 3, -1) @ Pq).reshape(Jp.shape)  # one product per estimate, then 3x3 blocks
    Fc = symmetrize(JpP @ np.swapaxes(Jp, -1, -2)) + robot.backbone_discrepancy(points_per_segment)
    return [Estimate(int(t), X[k], P[k], T[k], C[k], F[k], Fc[k], tuple(strain)) for k, t in enumerate(t_ns)]


def propagate_stream(robot: Robot, estimates: Iterable[Any], n_q: int,
                     points_per_segment: int = POINTS_PER_SEGMENT, chunk: int = PROPAGATE_CHUNK,
                     propagation: str = "linear", strain: StrainColumns = ()) -> Iterator[Estimate]:
    """:func:`propagate` over a stream of estimates (anything with ``t_ns``, ``mean`` and ``cov``,
    e.g. :class:`~iscr_fusion.estimation.tracker.TrackEstimate`), ``chunk`` at a time: constant memory."""
    it = iter(estimates)
    while batch := list(itertools.islice(it, chunk)):
        out = propagate(robot, [e.t_ns for e in batch], [e.mean for e in batch], [e.cov for e in batch], n_q,
                        points_per_segment, propagation, strain)
        for e, o in zip(batch, out):
            o.smoothed = bool(getattr(e, "smoothed", False))  # a smoothed stream beside the EKF keeps its mark
        yield from out


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = POINTS_PER_SEGMENT,
                 propagation: str = "linear") -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate of a run
    (``propagation``: ``linear`` or ``unscented``, :func:`propagate_state`)."""
    out: list[Estimate] = []
    for k in range(0, len(res.t_ns), PROPAGATE_CHUNK):
        sl = slice(k, k + PROPAGATE_CHUNK)
        out += propagate(robot, res.t_ns[sl], res.means[sl], res.covs[sl], res.n_q, points_per_segment,
                         propagation, strain_columns(robot, res.state_names))
    return out


PROPAGATIONS = ("linear", "unscented")
"""How a state covariance is carried to the tip and the backbone (``--propagation``)."""


def sigma_points(q: Array, P_q: Array) -> Array:
    """The ``2 n`` symmetric sigma points ``q +- sqrt(n) L_j`` (``P_q = L L^T``; columns ``L_j``
    of a symmetric square root, so a singular ``P_q`` is fine), equal weights ``1 / (2 n)``."""
    n = len(q)
    w, V = np.linalg.eigh(0.5 * (P_q + P_q.T))
    L = V * np.sqrt(np.clip(w, 0.0, None) * n)[None, :]
    out: Array = np.concatenate([q[None, :] + L.T, q[None, :] - L.T])
    return out


def tip_with_covariance_unscented(robot: Robot, q: Array, P_q: Array) -> tuple[Array, Array]:
    """Tip pose (4x4) at the mean ``q`` (unchanged) and its 6x6 covariance by the unscented transform.

    Each sigma point ``q_i`` (:func:`sigma_points`) gives the tip error ``e_i = [p_i - p;
    log(R_i R^T)]`` about the reported tip ``(R, p) = tip(q)``; the covariance is the mean of
    ``e_i e_i^T``, the spread of the tip about the reported estimate.  For a tip linear in ``q``
    it equals ``J P_q J^T``; where the shape is nonlinear in the state (a bend shortens the robot
    along its base-to-tip direction to second order) it keeps what the linearisation drops.
    """
    T = robot.tip(q)
    return T, _tip_spread(robot.tip(sigma_points(q, P_q)), T) + robot.tip_discrepancy  # one batched call


def backbone_with_covariance_unscented(robot: Robot, q: Array, P_q: Array,
                                       points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) at the mean ``q`` and their 3x3 position covariances (N, 3, 3) by
    the unscented transform (as :func:`tip_with_covariance_unscented`, positions only)."""
    F = robot.backbone(q, points_per_segment)
    return F, (_position_spread(robot.backbone(sigma_points(q, P_q), points_per_segment), F)
               + robot.backbone_discrepancy(points_per_segment))


def _tip_spread(Ts: Array, T: Array) -> Array:
    """The 6x6 mean of ``e_i e_i^T`` over the sigma points' tips ``Ts`` (K, 4, 4) about the reported
    tip ``T``, ``e_i = [p_i - p; log(R_i R^T)]`` (equal weights)."""
    from ..kinematics.lie import so3_log
    e = np.concatenate([Ts[:, :3, 3] - T[:3, 3], so3_log(Ts[:, :3, :3] @ T[:3, :3].T)], axis=1)
    return symmetrize(e.T @ e / len(e))


def _position_spread(Fs: Array, F: Array) -> Array:
    """The 3x3 mean spread (N, 3, 3) of the sigma points' backbone positions ``Fs`` (K, N, 4, 4)
    about the reported frames ``F`` (N, 4, 4) (equal weights)."""
    d = Fs[..., :3, 3] - F[None, :, :3, 3]
    return symmetrize(np.einsum("kni,knj->nij", d, d) / len(d))


StrainPart = tuple[Array, Array, Array, list[int]]
"""The strains of one estimate: ``eps`` (E,), ``Cov(eps)`` (E, E), ``Cov(q, eps)`` (n_q, E) and
their segments' positions in ``robot.segments``."""


def strain_part(x: Array, P: Array, n_q: int, strain: StrainColumns) -> StrainPart | None:
    """The :data:`StrainPart` of an estimate ``x``, ``P`` (None without strains)."""
    if not strain:
        return None
    i = [k for _, k in strain]
    return x[i], P[np.ix_(i, i)], P[:n_q, i], [j for j, _ in strain]


def propagate_state(robot: Robot, q: Array, P_q: Array, points_per_segment: int = POINTS_PER_SEGMENT,
                    propagation: str = "linear", strain: StrainPart | None = None
                    ) -> tuple[Array, Array, Array, Array]:
    """Tip pose and covariance, backbone frames and covariances of one state by ``propagation``;
    ``strain``: the estimate's axial strains (module docstring)."""
    if strain is not None:
        return _propagate_stretched(robot, q, P_q, points_per_segment, propagation, strain)
    if propagation == "unscented":
        T, C = tip_with_covariance_unscented(robot, q, P_q)
        F, Fc = backbone_with_covariance_unscented(robot, q, P_q, points_per_segment)
    elif propagation == "linear":
        T, C = tip_with_covariance(robot, q, P_q)
        F, Fc = backbone_with_covariance(robot, q, P_q, points_per_segment)
    else:
        raise ValueError(f"propagation must be one of {', '.join(PROPAGATIONS)}, not {propagation!r}")
    return T, C, F, Fc


def _propagate_stretched(robot: Robot, q: Array, P_q: Array, points_per_segment: int, propagation: str,
                         strain: StrainPart) -> tuple[Array, Array, Array, Array]:
    """:func:`propagate_state` over ``[q, eps]``: linear as :func:`propagate`; unscented with the
    sigma points of ``[q, eps]``, each mapped to its stretched tip and backbone."""
    eps, Pe, Pqe, segs = strain
    n = len(q)
    E = len(eps)
    x = np.concatenate([q, eps])
    P = np.block([[P_q, Pqe], [Pqe.T, Pe]])
    cols = list(zip(segs, range(n, n + E)))
    if propagation == "linear":
        (est,) = propagate(robot, [0], x[None], P[None], n, points_per_segment, "linear", cols)
        assert est.backbone_cov is not None
        return est.tip, est.tip_cov, est.backbone, est.backbone_cov
    if propagation != "unscented":
        raise ValueError(f"propagation must be one of {', '.join(PROPAGATIONS)}, not {propagation!r}")
    _check_points(points_per_segment)
    pts = np.concatenate([x[None], sigma_points(x, P)])
    Fq = robot.backbone(pts[:, :n], points_per_segment)
    Gt, Gb = stretch_jacobians(robot, Fq, segs)
    Ts = robot.tip(pts[:, :n])
    Ts[:, :3, 3] += np.einsum("bie,be->bi", Gt, pts[:, n:])
    Fq[..., :3, 3] += np.einsum("bnie,be->bni", Gb, pts[:, n:])
    return (Ts[0], _tip_spread(Ts[1:], Ts[0]) + robot.tip_discrepancy, Fq[0],
            _position_spread(Fq[1:], Fq[0]) + robot.backbone_discrepancy(points_per_segment))
