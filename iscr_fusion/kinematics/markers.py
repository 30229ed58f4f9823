"""The geometry of the RViz markers of one estimate, without any ROS type (``/iscr/estimate/markers``).

Shared by the live node (:mod:`iscr_fusion.ros.markers`, ``rclpy`` messages) and the estimate
bags (:mod:`iscr_fusion.io.markers`, rosbags messages), which only fill their own message types
from it:

* the backbone as a line strip through the backbone frames;
* a flat disk at each backbone frame, of the URDF's disk radius there
  (:meth:`~iscr_fusion.kinematics.urdf.FrameTree.disk_radius`);
* ``n``-sigma position ellipsoids at every :data:`ELLIPSOID_STRIDE`-th backbone frame and at each
  segment's end (:func:`ellipsoids`), and the tip's;
* the string and tendon paths ``p(s) + R(s) r(s)`` along the backbone (:meth:`MarkerGeometry.path_points`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._typing import Array
from .lie import quaternion_xyzw
from .robot import Robot
from .urdf import DISK_THICKNESS, FrameTree

ELLIPSOID_STRIDE = 5
"""An ellipsoid at every 5th backbone frame (and at each segment's end)."""
LINE_WIDTH = 0.003
"""Width [m] of the backbone line strip."""
STRING_WIDTH = 0.001
"""Width [m] of a string or tendon path."""
REJECTED_WIDTH = 0.004
"""Width [m] of the path of a rejected reading."""
JOINT_MARK = 0.03
"""Diameter [m] of the sphere at a rejected joint reading."""
COLORS = {"smoothed": (0.67, 0.27, 0.94, 1.0), "smoothed_tip": (0.67, 0.27, 0.94, 0.5),
          "backbone": (1.0, 0.55, 0.0, 1.0), "disk": (0.85, 0.55, 0.15, 0.6), "ellipsoid": (1.0, 0.8, 0.0, 0.3),
          "tip": (1.0, 0.25, 0.25, 0.5), "string": (0.35, 0.63, 1.0, 0.9), "rejected": (0.9, 0.0, 0.0, 1.0)}
"""RGBA of each kind of marker (the fixed-lag smoother's shape purple beside the EKF's orange)."""


def ellipsoids(covs: Array, sigma: float) -> tuple[Array, Array]:
    """Full axes and orientations of the ``sigma`` ellipsoids of 3x3 position covariances.

    With ``C = V diag(lambda) V^T`` (symmetrised), the axes are ``2 sigma sqrt(lambda_i)`` [m]
    (K, 3) (the diameters: a marker's scale is its full size) and the orientation is ``V`` made
    right-handed, as quaternions ``xyzw`` (K, 4)."""
    w, V = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    V[np.linalg.det(V) < 0, :, 0] *= -1.0
    return 2.0 * sigma * np.sqrt(np.clip(w, 0.0, None)), quaternion_xyzw(V)


class MarkerGeometry:
    """What the markers of the estimates of ``robot`` need that does not change between estimates.

    ``points_per_segment`` backbone frames per segment (the estimates' backbones, evenly spaced
    in arc length [m] like the URDF's disks); ``sigma``: the ellipsoids' ``n``-sigma.
    """

    def __init__(self, robot: Robot, points_per_segment: int, sigma: float) -> None:
        self.robot = robot
        self.pps = points_per_segment
        self.sigma = sigma
        tree = FrameTree(robot, points_per_segment)
        self.s = [tree.s[seg.name] for seg in robot.segments]
        self.disk_radius = np.array([tree.disk_radius(seg, float(x)) for seg, s in zip(robot.segments, self.s)
                                     for x in s])
        self.thickness = min([DISK_THICKNESS] + [0.5 * float(s[1] - s[0]) for s in self.s])
        self.n_points = len(robot.segments) * points_per_segment
        ends = {k * points_per_segment - 1 for k in range(1, len(robot.segments) + 1)}
        self.ellipsoid_index = sorted(set(range(0, self.n_points, ELLIPSOID_STRIDE)) | ends)
        # routing offsets r(s) of every string and tendon at the backbone frames of its segment
        self.paths: dict[str, tuple[int, NDArray[np.intp], Array]] = {}
        for i, (seg, s) in enumerate(zip(robot.segments, self.s)):
            for p in [*seg.strings.paths, *seg.tendons.paths]:
                keep = np.flatnonzero(s <= p.end + 1e-12)
                self.paths[p.name] = (i, keep, p.routing.offsets(s[keep])[0])
        self.string_names = list(robot.string_names)
        self.joint_index = {j.name: k for k, j in enumerate(robot.joints)}

    def path_points(self, frames: Array, name: str) -> Array:
        """The points ``p + R r`` [m] (M, 3) of string or tendon ``name`` along the backbone ``frames``."""
        i, keep, r = self.paths[name]
        F = frames[i * self.pps:(i + 1) * self.pps][keep]
        out: Array = F[:, :3, 3] + np.einsum("kij,kj->ki", F[:, :3, :3], r)
        return out

    def backbone_ellipsoids(self, frames: Array, covs: Array) -> tuple[Array, Array, Array]:
        """Centres [m] (E, 3), full axes [m] (E, 3) and ``xyzw`` orientations (E, 4) of the ellipsoids
        at :attr:`ellipsoid_index` of the backbone ``frames`` (N, 4, 4) with position covariances ``covs``."""
        idx = self.ellipsoid_index
        axes, q = ellipsoids(covs[idx], self.sigma)
        return frames[idx, :3, 3], axes, q

    def tip_ellipsoid(self, tip_cov: Array) -> tuple[Array, Array]:
        """Full axes [m] (3,) and ``xyzw`` orientation (4,) of the tip's ellipsoid, from the position
        block of its 6x6 covariance."""
        a, q = ellipsoids(np.asarray(tip_cov)[None, :3, :3], self.sigma)
        return a[0], q[0]
