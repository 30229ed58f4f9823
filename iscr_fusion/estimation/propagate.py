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


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = POINTS_PER_SEGMENT) -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate of a run."""
    out = []
    n = res.n_q
    for t, x, P in zip(res.t_ns, res.means, res.covs):
        T, C = tip_with_covariance(robot, x[:n], P[:n, :n])
        F, Fc = backbone_with_covariance(robot, x[:n], P[:n, :n], points_per_segment)
        out.append(Estimate(t, x, P, T, C, F, Fc))
    return out
