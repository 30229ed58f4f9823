"""Uncertainty of the tip and the backbone from a state covariance (first order).

``tip_cov = J P_q J^T`` with ``J = robot.tip_jacobian(q)`` (rows ``dp/dq``, then ``dtheta/dq``;
conventions section 4) and ``P_q`` the robot-state block of the estimation covariance.  A
backbone point's 3x3 position covariance is ``J_p P_q J_p^T`` with ``J_p = dp/dq``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .robot import Robot

Array = NDArray[np.float64]


def symmetrize(P: Array) -> Array:
    """``(P + P^T) / 2``."""
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def tip_with_covariance(robot: Robot, q: Array, P_q: Array) -> tuple[Array, Array]:
    """Tip pose (4x4) and its 6x6 covariance over (x, y, z, rot x, rot y, rot z), base frame."""
    T, J = robot.tip_and_jacobian(q)
    return T, symmetrize(J @ P_q @ J.T)


def backbone_with_covariance(robot: Robot, q: Array, P_q: Array,
                             points_per_segment: int = 21) -> tuple[Array, Array]:
    """Backbone frames (N, 4, 4) and 3x3 position covariances (N, 3, 3) in the base frame."""
    F, Jp = robot.backbone_and_jacobians(q, points_per_segment)
    assert Jp is not None
    return F, symmetrize(Jp @ P_q @ np.swapaxes(Jp, -1, -2))
