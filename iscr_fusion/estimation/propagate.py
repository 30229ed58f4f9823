"""Uncertainty of the tip and the backbone from a state covariance (first order).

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
              n_q: int, points_per_segment: int = POINTS_PER_SEGMENT) -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances of a batch of estimates, in one
    batched kinematics call (``J P_q J^T`` for all of them at once)."""
    if not len(t_ns):
        return []
    X = np.asarray(means, dtype=float)
    P = np.asarray(covs, dtype=float)
    q, Pq = X[:, :n_q], P[:, :n_q, :n_q]
    T, J, F, Jp = robot.tip_and_backbone(q, points_per_segment)
    C = symmetrize(J @ Pq @ np.swapaxes(J, -1, -2))
    B, N = Jp.shape[:2]
    JpP = (Jp.reshape(B, N * 3, n_q) @ Pq).reshape(Jp.shape)  # one product per estimate, then 3x3 blocks
    Fc = symmetrize(JpP @ np.swapaxes(Jp, -1, -2))
    return [Estimate(int(t), X[k], P[k], T[k], C[k], F[k], Fc[k]) for k, t in enumerate(t_ns)]


def propagate_stream(robot: Robot, estimates: Iterable[Any], n_q: int,
                     points_per_segment: int = POINTS_PER_SEGMENT, chunk: int = PROPAGATE_CHUNK) -> Iterator[Estimate]:
    """:func:`propagate` over a stream of estimates (anything with ``t_ns``, ``mean`` and ``cov``,
    e.g. :class:`~iscr_fusion.estimation.tracker.TrackEstimate`), ``chunk`` at a time: constant memory."""
    it = iter(estimates)
    while batch := list(itertools.islice(it, chunk)):
        yield from propagate(robot, [e.t_ns for e in batch], [e.mean for e in batch], [e.cov for e in batch], n_q,
                             points_per_segment)


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = POINTS_PER_SEGMENT) -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate of a run."""
    out: list[Estimate] = []
    for k in range(0, len(res.t_ns), PROPAGATE_CHUNK):
        sl = slice(k, k + PROPAGATE_CHUNK)
        out += propagate(robot, res.t_ns[sl], res.means[sl], res.covs[sl], res.n_q, points_per_segment)
    return out
