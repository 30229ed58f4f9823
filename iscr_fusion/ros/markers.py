"""RViz markers of one estimate (``/iscr/estimate/markers``, ``visualization_msgs/MarkerArray``).

All in the base frame, stamped with the estimate, with fixed ids per namespace (RViz updates them
in place):

* ``backbone``: the backbone as a line strip through the estimate's backbone frames;
* ``disks``: a flat cylinder at each backbone frame, of the URDF's disk radius there;
* ``ellipsoids``: ``n``-sigma position ellipsoids at every :data:`ELLIPSOID_STRIDE`-th backbone
  frame and at each segment's end: spheres scaled to the full axes ``2 n sqrt(lambda_i)`` and
  turned onto the eigenvectors of the 3x3 position covariance;
* ``tip``: the tip's ``n``-sigma ellipsoid (from the tip covariance's position block);
* ``strings``: the string paths ``p + R r`` along the backbone;
* ``rejected``: readings the gate rejected, highlighted in red: the path of a rejected string or
  tendon (thick), a sphere at a rejected joint, each with its name as text; markers of earlier
  rejections are deleted (``DELETE``) when the reading is accepted again.

The geometry is :mod:`iscr_fusion.kinematics.markers` (shared with the estimate bags).  The
markers are built once and updated in place for each estimate (a message is copied when it is
published), which makes an array about five times cheaper than building it anew.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .._typing import Array
from ..estimation.tracker import TrackEstimate
from ..kinematics.lie import quaternion_xyzw
from ..kinematics.markers import (
    COLORS,
    ELLIPSOID_STRIDE,
    JOINT_MARK,
    LINE_WIDTH,
    REJECTED_WIDTH,
    STRING_WIDTH,
    MarkerGeometry,
    ellipsoids,
)
from ..kinematics.robot import Robot
from .messages import set_pose, stamp

__all__ = ["COLORS", "ELLIPSOID_STRIDE", "MarkerBuilder", "ellipsoids"]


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

    def __init__(self, robot: Robot, points_per_segment: int, sigma: float, frame_id: str) -> None:
        self.robot = robot
        self.pps = points_per_segment
        self.sigma = sigma
        self.geometry = geo = MarkerGeometry(robot, points_per_segment, sigma)
        self.s, self.disk_radius, self.thickness = geo.s, geo.disk_radius, geo.thickness
        n = geo.n_points
        self.ellipsoid_index = geo.ellipsoid_index
        self.paths = geo.paths
        self.string_names = geo.string_names
        self.joint_index = geo.joint_index
        self.header = Header(frame_id=frame_id)  # shared by every marker; its stamp is set per estimate
        self.backbone = self._marker("backbone", 0, Marker.LINE_STRIP, "backbone", n_points=n,
                                     scale=Vector3(x=LINE_WIDTH))
        self.disks = [self._marker("disks", k, Marker.CYLINDER, "disk", scale=Vector3(
            x=2.0 * float(r), y=2.0 * float(r), z=self.thickness)) for k, r in enumerate(self.disk_radius)]
        self.ellipsoids = [self._marker("ellipsoids", j, Marker.SPHERE, "ellipsoid")
                           for j in range(len(self.ellipsoid_index))]
        self.tip = self._marker("tip", 0, Marker.SPHERE, "tip")
        self.strings = [self._marker("strings", j, Marker.LINE_STRIP, "string", n_points=len(self.paths[name][1]),
                                     scale=Vector3(x=STRING_WIDTH)) for j, name in enumerate(self.string_names)]
        self._rejected_ids: set[int] = set()

    def _marker(self, ns: str, mid: int, kind: int, color: str, n_points: int = 0, **fields: object) -> Marker:
        m = Marker(ns=ns, id=mid, type=kind, action=Marker.ADD, color=_color(color), **fields)
        m.header = self.header
        if n_points:
            m.points = [Point() for _ in range(n_points)]
        return m

    def path_points(self, frames: Array, name: str) -> Array:
        """The points ``p + R r`` (M, 3) of string or tendon ``name`` along the backbone ``frames``."""
        return self.geometry.path_points(frames, name)

    def build(self, est: TrackEstimate, frames: Array, covs: Array) -> MarkerArray:
        """The markers of ``est`` with its backbone ``frames`` (N, 4, 4) and position covariances ``covs``."""
        self.header.stamp = stamp(est.t_ns)
        pts = frames[:, :3, 3]
        _set_points(self.backbone, pts)
        qd = quaternion_xyzw(frames[:, :3, :3]).tolist()
        for m, p, q in zip(self.disks, pts.tolist(), qd):
            set_pose(m.pose, p, q)
        idx = self.ellipsoid_index
        axes, qe = ellipsoids(covs[idx], self.sigma)
        for m, p, a, q in zip(self.ellipsoids, pts[idx].tolist(), axes.tolist(), qe.tolist()):
            set_pose(m.pose, p, q)
            _set_scale(m.scale, a)
        at, qt = ellipsoids(est.tip_cov[None, :3, :3], self.sigma)
        set_pose(self.tip.pose, est.tip[:3, 3].tolist(), qt[0].tolist())
        _set_scale(self.tip.scale, at[0].tolist())
        for m, name in zip(self.strings, self.string_names):
            _set_points(m, self.path_points(frames, name))
        out = [self.backbone, *self.disks, *self.ellipsoids, self.tip, *self.strings]
        mid = 0
        for name in est.rejected:
            if name in self.paths:
                P = self.path_points(frames, name)
                out.append(self._rejected(mid, Marker.LINE_STRIP, points=_points(P), scale=Vector3(x=REJECTED_WIDTH)))
                anchor = P[-1]
            elif name in self.joint_index:
                anchor = self.robot.joint_frames(est.q)[self.joint_index[name]][1][:3, 3]
                out.append(self._rejected(mid, Marker.SPHERE, pose=_pose(anchor),
                                          scale=Vector3(x=JOINT_MARK, y=JOINT_MARK, z=JOINT_MARK)))
            else:
                continue
            out.append(self._rejected(mid + 1, Marker.TEXT_VIEW_FACING, pose=_pose(anchor + np.array([0.0, 0.0, 0.02])),
                                      scale=Vector3(z=0.015), text=f"rejected {name}"))
            mid += 2
        ids = set(range(mid))
        for old in sorted(self._rejected_ids - ids):
            gone = Marker(ns="rejected", id=old, action=Marker.DELETE)
            gone.header = self.header
            out.append(gone)
        self._rejected_ids = ids
        return MarkerArray(markers=out)

    def _rejected(self, mid: int, kind: int, **fields: object) -> Marker:
        m = Marker(ns="rejected", id=mid, type=kind, action=Marker.ADD, color=_color("rejected"), **fields)
        m.header = self.header
        return m


def _set_scale(v: Vector3, a: list[float]) -> None:
    v.x, v.y, v.z = a


def _set_points(m: Marker, P: Array) -> None:
    for point, (x, y, z) in zip(m.points, P.tolist()):
        point.x, point.y, point.z = x, y, z


class SmoothedMarkers:
    """The markers of the fixed-lag smoother's estimates (``--lag``, ``/iscr/estimate/smoothed/markers``):
    namespaces ``smoothed/backbone`` (a line strip through the backbone frames) and ``smoothed/tip``
    (the tip's ``n``-sigma ellipsoid), in purple beside the EKF's orange; built once, updated in place."""

    def __init__(self, n_frames: int, sigma: float, frame_id: str) -> None:
        self.sigma = sigma
        self.header = Header(frame_id=frame_id)
        self.backbone = Marker(ns="smoothed/backbone", id=0, type=Marker.LINE_STRIP, action=Marker.ADD,
                               color=_color("smoothed"), scale=Vector3(x=LINE_WIDTH))
        self.backbone.header = self.header
        self.backbone.points = [Point() for _ in range(n_frames)]
        self.tip = Marker(ns="smoothed/tip", id=0, type=Marker.SPHERE, action=Marker.ADD, color=_color("smoothed_tip"))
        self.tip.header = self.header

    def build(self, t_ns: int, tip: Array, tip_cov: Array, frames: Array) -> MarkerArray:
        """The markers of one smoothed estimate (stamp, tip pose and covariance, backbone frames)."""
        self.header.stamp = stamp(t_ns)
        _set_points(self.backbone, frames[:, :3, 3])
        at, qt = ellipsoids(tip_cov[None, :3, :3], self.sigma)
        set_pose(self.tip.pose, tip[:3, 3].tolist(), qt[0].tolist())
        _set_scale(self.tip.scale, at[0].tolist())
        return MarkerArray(markers=[self.backbone, self.tip])
