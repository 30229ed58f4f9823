"""Uncertainty of the tip and the backbone from a state covariance (first order).

``tip_cov = J P_q J^T`` with ``J = robot.tip_jacobian(q)`` (rows ``dp/dq``, then ``dtheta/dq``;
``datasets/README.md`` section 4) and ``P_q`` the robot-state block of the estimation
covariance.  A backbone point's 3x3 position covariance is ``J_p P_q J_p^T`` with ``J_p = dp/dq``.
"""

from __future__ import annotations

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


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = POINTS_PER_SEGMENT,
                 propagation: str = "linear") -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate of a run
    (``propagation``: ``linear`` or ``unscented``, :func:`propagate`)."""
    if propagation != "linear":
        return [Estimate(t, x, P, *propagate(robot, x[: res.n_q], P[: res.n_q, : res.n_q], points_per_segment,
                                             propagation)) for t, x, P in zip(res.t_ns, res.means, res.covs)]
    out = []
    n = res.n_q
    for t, x, P in zip(res.t_ns, res.means, res.covs):
        T, C = tip_with_covariance(robot, x[:n], P[:n, :n])
        F, Fc = backbone_with_covariance(robot, x[:n], P[:n, :n], points_per_segment)
        out.append(Estimate(t, x, P, T, C, F, Fc))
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
    Ts = np.stack([robot.tip(x) for x in pts])
    e = np.concatenate([Ts[:, :3, 3] - T[:3, 3], so3_log(Ts[:, :3, :3] @ T[:3, :3].T)], axis=1)
    return T, symmetrize(e.T @ e / len(pts))


def backbone_with_covariance_unscented(robot: Robot, q: Array, P_q: Array,
                                       points_per_segment: int = POINTS_PER_SEGMENT) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) at the mean ``q`` and their 3x3 position covariances (N, 3, 3) by
    the unscented transform (as :func:`tip_with_covariance_unscented`, positions only)."""
    F = robot.backbone(q, points_per_segment)
    pts = sigma_points(q, P_q)
    e = np.stack([robot.backbone(x, points_per_segment)[:, :3, 3] for x in pts]) - F[None, :, :3, 3]
    return F, symmetrize(np.einsum("kni,knj->nij", e, e) / len(pts))


def propagate(robot: Robot, q: Array, P_q: Array, points_per_segment: int = POINTS_PER_SEGMENT,
              propagation: str = "linear") -> tuple[Array, Array, Array, Array]:
    """Tip pose and covariance, backbone frames and covariances by ``propagation``."""
    if propagation == "unscented":
        T, C = tip_with_covariance_unscented(robot, q, P_q)
        F, Fc = backbone_with_covariance_unscented(robot, q, P_q, points_per_segment)
    elif propagation == "linear":
        T, C = tip_with_covariance(robot, q, P_q)
        F, Fc = backbone_with_covariance(robot, q, P_q, points_per_segment)
    else:
        raise ValueError(f"propagation must be one of {', '.join(PROPAGATIONS)}, not {propagation!r}")
    return T, C, F, Fc
