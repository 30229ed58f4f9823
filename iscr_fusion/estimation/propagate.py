"""Uncertainty of the tip and the backbone from a state covariance (first order, or unscented).

``tip_cov = J P_q J^T`` with ``J = robot.tip_jacobian(q)`` (rows ``dp/dq``, then ``dtheta/dq``;
``datasets/README.md`` section 4) and ``P_q`` the robot-state block of the estimation
covariance.  A backbone point's 3x3 position covariance is ``J_p P_q J_p^T`` with ``J_p = dp/dq``.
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


def tip_with_covariance(robot: Robot, q: Array, P_q: Array) -> tuple[Array, Array]:
    """Tip pose (4x4) and its 6x6 covariance over (x, y, z, rot x, rot y, rot z), base frame."""
    T, J = robot.tip_and_jacobian(q)
    return T, symmetrize(J @ P_q @ J.T)


def backbone_with_covariance(robot: Robot, q: Array, P_q: Array,
                             points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) and 3x3 position covariances (N, 3, 3) in the base frame."""
    F, Jp = robot.backbone_and_jacobians(q, points_per_segment)
    assert Jp is not None
    return F, symmetrize(Jp @ P_q @ np.swapaxes(Jp, -1, -2))


PROPAGATE_CHUNK = 256
"""States propagated to the tip and the backbone in one batched kinematics call."""


def propagate(robot: Robot, t_ns: Sequence[int], means: Sequence[Array] | Array, covs: Sequence[Array] | Array,
              n_q: int, points_per_segment: int = POINTS_PER_SEGMENT, propagation: str = "linear") -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances of a batch of estimates: ``linear``
    in one batched kinematics call (``J P_q J^T`` for all of them at once), ``unscented`` by
    :func:`propagate_state` for each."""
    if not len(t_ns):
        return []
    X = np.asarray(means, dtype=float)
    P = np.asarray(covs, dtype=float)
    q, Pq = X[:, :n_q], P[:, :n_q, :n_q]
    if propagation != "linear":
        return [Estimate(int(t), X[k], P[k], *propagate_state(robot, q[k], Pq[k], points_per_segment, propagation))
                for k, t in enumerate(t_ns)]
    T, J, F, Jp = robot.tip_and_backbone(q, points_per_segment)
    C = symmetrize(J @ Pq @ np.swapaxes(J, -1, -2))
    B, N = Jp.shape[:2]
    JpP = (Jp.reshape(B, N * 3, n_q) @ Pq).reshape(Jp.shape)  # one product per estimate, then 3x3 blocks
    Fc = symmetrize(JpP @ np.swapaxes(Jp, -1, -2))
    return [Estimate(int(t), X[k], P[k], T[k], C[k], F[k], Fc[k]) for k, t in enumerate(t_ns)]


def propagate_stream(robot: Robot, estimates: Iterable[Any], n_q: int,
                     points_per_segment: int = POINTS_PER_SEGMENT, chunk: int = PROPAGATE_CHUNK,
                     propagation: str = "linear") -> Iterator[Estimate]:
    """:func:`propagate` over a stream of estimates (anything with ``t_ns``, ``mean`` and ``cov``,
    e.g. :class:`~iscr_fusion.estimation.tracker.TrackEstimate`), ``chunk`` at a time: constant memory."""
    it = iter(estimates)
    while batch := list(itertools.islice(it, chunk)):
        yield from propagate(robot, [e.t_ns for e in batch], [e.mean for e in batch], [e.cov for e in batch], n_q,
                             points_per_segment, propagation)


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = POINTS_PER_SEGMENT,
                 propagation: str = "linear") -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate of a run
    (``propagation``: ``linear`` or ``unscented``, :func:`propagate_state`)."""
    out: list[Estimate] = []
    for k in range(0, len(res.t_ns), PROPAGATE_CHUNK):
        sl = slice(k, k + PROPAGATE_CHUNK)
        out += propagate(robot, res.t_ns[sl], res.means[sl], res.covs[sl], res.n_q, points_per_segment,
                         propagation)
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
    from ..kinematics.lie import so3_log
    T = robot.tip(q)
    pts = sigma_points(q, P_q)
    Ts = robot.tip(pts)  # one batched call over the sigma points
    e = np.concatenate([Ts[:, :3, 3] - T[:3, 3], so3_log(Ts[:, :3, :3] @ T[:3, :3].T)], axis=1)
    return T, symmetrize(e.T @ e / len(pts))


def backbone_with_covariance_unscented(robot: Robot, q: Array, P_q: Array,
                                       points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) at the mean ``q`` and their 3x3 position covariances (N, 3, 3) by
    the unscented transform (as :func:`tip_with_covariance_unscented`, positions only)."""
    F = robot.backbone(q, points_per_segment)
    pts = sigma_points(q, P_q)
    e = robot.backbone(pts, points_per_segment)[..., :3, 3] - F[None, :, :3, 3]
    return F, symmetrize(np.einsum("kni,knj->nij", e, e) / len(pts))


def propagate_state(robot: Robot, q: Array, P_q: Array, points_per_segment: int = POINTS_PER_SEGMENT,
                    propagation: str = "linear") -> tuple[Array, Array, Array, Array]:
    """Tip pose and covariance, backbone frames and covariances of one state by ``propagation``."""
    if propagation == "unscented":
        T, C = tip_with_covariance_unscented(robot, q, P_q)
        F, Fc = backbone_with_covariance_unscented(robot, q, P_q, points_per_segment)
    elif propagation == "linear":
        T, C = tip_with_covariance(robot, q, P_q)
        F, Fc = backbone_with_covariance(robot, q, P_q, points_per_segment)
    else:
        raise ValueError(f"propagation must be one of {', '.join(PROPAGATIONS)}, not {propagation!r}")
    return T, C, F, Fc
