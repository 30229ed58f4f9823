"""RViz markers of one estimate (``/iscr/estimate/markers``, ``visualization_msgs/MarkerArray``).

Every array starts with a ``DELETEALL`` marker, then (all in the base frame, stamped with the
estimate), by namespace:

* ``backbone``: the backbone as a line strip through the estimate's backbone frames;
* ``disks``: a flat cylinder at each backbone frame, of the URDF's disk radius there;
* ``ellipsoids``: ``n``-sigma position ellipsoids at every :data:`ELLIPSOID_STRIDE`-th backbone
  frame and at each segment's end: spheres scaled to the full axes ``2 n sqrt(lambda_i)`` and
  turned onto the eigenvectors of the 3x3 position covariance;
* ``tip``: the tip's ``n``-sigma ellipsoid (from the tip covariance's position block);
* ``strings``: the string paths ``p + R r`` along the backbone;
* ``rejected``: readings the gate rejected, highlighted in red: the path of a rejected string or
  tendon (thick), a sphere at a rejected joint, each with its name as text.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from numpy.typing import NDArray
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .._typing import Array
from ..estimation.tracker import TrackEstimate
from ..kinematics.lie import quaternion_xyzw
from ..kinematics.robot import Robot
from ..kinematics.urdf import DISK_THICKNESS, FrameTree
from .messages import header

ELLIPSOID_STRIDE = 5
"""An ellipsoid at every 5th backbone frame (and at each segment's end)."""
LINE_WIDTH = 0.003
STRING_WIDTH = 0.001
REJECTED_WIDTH = 0.004
COLORS = {"backbone": (1.0, 0.55, 0.0, 1.0), "disk": (0.85, 0.55, 0.15, 0.6), "ellipsoid": (1.0, 0.8, 0.0, 0.3),
          "tip": (1.0, 0.25, 0.25, 0.5), "string": (0.35, 0.63, 1.0, 0.9), "rejected": (0.9, 0.0, 0.0, 1.0)}


def ellipsoids(covs: Array, sigma: float) -> tuple[Array, Array]:
    """Full axes ``2 sigma sqrt(lambda_i)`` (K, 3) and orientations ``xyzw`` (K, 4) of 3x3 covariances
    (K, 3, 3): the eigenvectors as a right-handed rotation."""
    w, V = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    V[np.linalg.det(V) < 0, :, 0] *= -1.0
    return 2.0 * sigma * np.sqrt(np.clip(w, 0.0, None)), quaternion_xyzw(V)


def _color(name: str) -> ColorRGBA:
    r, g, b, a = COLORS[name]
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _pose(p: Array, q: Array | None = None) -> Pose:
    x, y, z = (float(v) for v in p)
    if q is None:
        return Pose(position=Point(x=x, y=y, z=z))
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                                     w=float(q[3])))


def _points(P: Array) -> list[Point]:
    return [Point(x=a, y=b, z=c) for a, b, c in P.tolist()]


class MarkerBuilder:
    """Builds the :class:`MarkerArray` of estimates of ``robot`` with ``points_per_segment`` backbone frames."""

    def __init__(self, robot: Robot, points_per_segment: int, sigma: float) -> None:
        self.robot = robot
        self.pps = points_per_segment
        self.sigma = sigma
        tree = FrameTree(robot, points_per_segment)
        self.s = [tree.s[seg.name] for seg in robot.segments]
        self.disk_radius = np.array([tree.disk_radius(seg, float(x)) for seg, s in zip(robot.segments, self.s)
                                     for x in s])
        self.thickness = min([DISK_THICKNESS] + [0.5 * float(s[1] - s[0]) for s in self.s])
        n = len(robot.segments) * points_per_segment
        ends = {k * points_per_segment - 1 for k in range(1, len(robot.segments) + 1)}
        self.ellipsoid_index = sorted(set(range(0, n, ELLIPSOID_STRIDE)) | ends)
        # routing offsets r(s) of every string and tendon at the backbone frames of its segment
        self.paths: dict[str, tuple[int, NDArray[np.intp], Array]] = {}
        for i, (seg, s) in enumerate(zip(robot.segments, self.s)):
            for p in [*seg.strings.paths, *seg.tendons.paths]:
                keep = np.flatnonzero(s <= p.end + 1e-12)
                self.paths[p.name] = (i, keep, p.routing.offsets(s[keep])[0])
        self.string_names = list(robot.string_names)
        self.joint_index = {j.name: k for k, j in enumerate(robot.joints)}

    def path_points(self, frames: Array, name: str) -> Array:
        """The points ``p + R r`` (M, 3) of string or tendon ``name`` along the backbone ``frames``."""
        i, keep, r = self.paths[name]
        F = frames[i * self.pps:(i + 1) * self.pps][keep]
        out: Array = F[:, :3, 3] + np.einsum("kij,kj->ki", F[:, :3, :3], r)
        return out

    def _marker(self, h: object, ns: str, mid: int, kind: int, color: str, **fields: object) -> Marker:
        return Marker(header=h, ns=ns, id=mid, type=kind, action=Marker.ADD, color=_color(color), **fields)

    def build(self, est: TrackEstimate, frames: Array, covs: Array, frame_id: str) -> MarkerArray:
        """The markers of ``est`` with its backbone ``frames`` (N, 4, 4) and position covariances ``covs``."""
        h = header(est.t_ns, frame_id)
        out = [Marker(header=h, action=Marker.DELETEALL)]
        pts = frames[:, :3, 3]
        out.append(self._marker(h, "backbone", 0, Marker.LINE_STRIP, "backbone", points=_points(pts),
                                scale=Vector3(x=LINE_WIDTH), pose=Pose()))
        qd = quaternion_xyzw(frames[:, :3, :3])
        for k in range(len(frames)):
            d = 2.0 * float(self.disk_radius[k])
            out.append(self._marker(h, "disks", k, Marker.CYLINDER, "disk", pose=_pose(pts[k], qd[k]),
                                    scale=Vector3(x=d, y=d, z=self.thickness)))
        idx = self.ellipsoid_index
        axes, qe = ellipsoids(covs[idx], self.sigma)
        for j, (k, a, q) in enumerate(zip(idx, axes, qe)):
            out.append(self._marker(h, "ellipsoids", j, Marker.SPHERE, "ellipsoid", pose=_pose(pts[k], q),
                                    scale=Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))))
        at, qt = ellipsoids(est.tip_cov[None, :3, :3], self.sigma)
        out.append(self._marker(h, "tip", 0, Marker.SPHERE, "tip", pose=_pose(est.tip[:3, 3], qt[0]),
                                scale=Vector3(x=float(at[0, 0]), y=float(at[0, 1]), z=float(at[0, 2]))))
        for j, name in enumerate(self.string_names):
            out.append(self._marker(h, "strings", j, Marker.LINE_STRIP, "string", pose=Pose(),
                                    points=_points(self.path_points(frames, name)), scale=Vector3(x=STRING_WIDTH)))
        mid = 0
        for name in est.rejected:
            if name in self.paths:
                P = self.path_points(frames, name)
                out.append(self._marker(h, "rejected", mid, Marker.LINE_STRIP, "rejected", pose=Pose(),
                                        points=_points(P), scale=Vector3(x=REJECTED_WIDTH)))
                anchor = P[-1]
            elif name in self.joint_index:
                anchor = self.robot.joint_frames(est.q)[self.joint_index[name]][1][:3, 3]
                out.append(self._marker(h, "rejected", mid, Marker.SPHERE, "rejected", pose=_pose(anchor),
                                        scale=Vector3(x=0.03, y=0.03, z=0.03)))
            else:
                continue
            out.append(self._marker(h, "rejected", mid + 1, Marker.TEXT_VIEW_FACING, "rejected",
                                    pose=_pose(anchor + np.array([0.0, 0.0, 0.02])), scale=Vector3(z=0.015),
                                    text=f"rejected {name}"))
            mid += 2
        return MarkerArray(markers=out)
