"""The node's messages without DDS: the estimate messages updated in place, /tf transforms, markers."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")

from iscr_fusion.estimation.tracker import Tracker
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.kinematics.lie import rotation_from_quaternion
from iscr_fusion.kinematics.urdf import FrameTree
from iscr_fusion.ros.markers import MarkerBuilder, ellipsoids
from iscr_fusion.ros.messages import BadMessage, EstimateMessages, joint_state, measurement, transforms
from iscr_fusion.simulation.simulate import simulate


@pytest.fixture(scope="module")
def estimates(iscr):
    sim = simulate(iscr, duration=0.2, rate=20.0, seed=5)
    tr = Tracker(iscr)
    out = []
    for (t, s), (_, j) in zip(sim.strings, sim.joints):
        tr.update(t, strings=s)
        out.append(tr.update(t, joints=j))
    return out


def matrix(p, q) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_from_quaternion(np.array([q.x, q.y, q.z, q.w]))
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def test_estimate_messages_are_updated_in_place(iscr, estimates):
    names = Tracker(iscr).layout.names  # q, then the strains
    msgs = EstimateMessages("base", 42, names)
    for est in estimates[:3]:
        frames = iscr.backbone(est.q)
        msgs.update(est.t_ns, est.tip, est.tip_cov, frames, est.mean, est.cov)
        assert msgs.tip.header.stamp.sec * 10**9 + msgs.tip.header.stamp.nanosec == est.t_ns
        assert msgs.backbone.header.frame_id == msgs.tip.header.frame_id == "base"
        assert np.allclose(matrix(msgs.tip.pose.pose.position, msgs.tip.pose.pose.orientation), est.tip, atol=1e-12)
        assert np.array_equal(np.reshape(msgs.tip.pose.covariance, (6, 6)), est.tip_cov)
        B = np.stack([matrix(p.position, p.orientation) for p in msgs.backbone.poses])
        assert np.allclose(B, frames, atol=1e-12)
        n = len(est.mean)
        assert np.array_equal(np.asarray(msgs.state.data), np.concatenate([est.mean, est.cov.ravel()]))
        assert [d.label for d in msgs.state.layout.dim] == ["state", "covariance", *names]
        assert [d.size for d in msgs.state.layout.dim[:2]] == [n, n * n]


def test_tf_transforms_compose_to_the_frames(iscr, estimates):
    tree = FrameTree(iscr)
    est = estimates[-1]
    ts = transforms(est.t_ns, tree.edges, tree.transforms(est.q))
    assert [(x.header.frame_id, x.child_frame_id) for x in ts] == tree.edges
    world = {"base": np.eye(4)}
    for x in ts:
        assert x.header.stamp.sec * 10**9 + x.header.stamp.nanosec == est.t_ns
        world[x.child_frame_id] = world[x.header.frame_id] @ matrix(x.transform.translation, x.transform.rotation)
    assert np.allclose(np.stack([world[n] for n in tree.names]), tree.world(est.q), atol=1e-12)


def test_markers_ellipsoids_and_rejections(iscr, estimates):
    mb = MarkerBuilder(iscr, 21, 2.0, "base")
    est = estimates[-1]
    frames, covs = est.backbone(21)
    ma = mb.build(est, frames, covs)
    by_ns = {}
    for m in ma.markers:
        by_ns.setdefault(m.ns, []).append(m)
    assert len(by_ns["disks"]) == 42 and len(by_ns["backbone"][0].points) == 42 and "rejected" not in by_ns
    # an ellipsoid's axes are 2 n sqrt(eigenvalues), its orientation the eigenvectors
    k = mb.ellipsoid_index[3]
    e = by_ns["ellipsoids"][3]
    w, V = np.linalg.eigh(covs[k])
    R = rotation_from_quaternion(np.array([e.pose.orientation.x, e.pose.orientation.y, e.pose.orientation.z,
                                           e.pose.orientation.w]))
    axes = np.array([e.scale.x, e.scale.y, e.scale.z])
    assert np.allclose(axes, 4.0 * np.sqrt(w), rtol=1e-9)
    assert np.allclose(R @ np.diag((axes / 4.0) ** 2) @ R.T, covs[k], atol=1e-15 + 1e-9 * np.abs(covs[k]).max())
    assert np.allclose([e.pose.position.x, e.pose.position.y, e.pose.position.z], frames[k, :3, 3])
    half, q = ellipsoids(covs[:2], 1.0)
    assert half.shape == (2, 3) and q.shape == (2, 4)
    # a rejection is highlighted, then deleted when the reading is accepted again
    est.rejected = ["seg1/s2", "j2"]
    ma = mb.build(est, frames, covs)
    rej = [m for m in ma.markers if m.ns == "rejected"]
    assert [m.text for m in rej if m.text] == ["rejected seg1/s2", "rejected j2"] and len(rej) == 4
    strip = next(m for m in rej if m.type == m.LINE_STRIP)
    assert np.allclose([(p.x, p.y, p.z) for p in strip.points], mb.path_points(frames, "seg1/s2"))
    est.rejected = []
    ma = mb.build(est, frames, covs)
    gone = [m for m in ma.markers if m.ns == "rejected"]
    assert sorted(m.id for m in gone) == [0, 1, 2, 3] and {m.action for m in gone} == {2}  # DELETE


def test_sensor_messages_round_trip_and_bad_ones_are_refused():
    m = Measurement(1_700_000_000_123_456_789, "strings", {"seg1/s1": 0.001, "seg1/s2": math.nan})
    msg = joint_state(m, "base")
    back = measurement(msg, "strings", receive_ns=5)
    assert back.t_ns == m.t_ns and back.kind == "strings" and back.readings.keys() == m.readings.keys()
    assert back.readings["seg1/s1"] == 0.001 and math.isnan(back.readings["seg1/s2"])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
    assert measurement(msg, "joints", receive_ns=42).t_ns == 42  # stamp zero: the receive time
    msg.position = [0.1]
    with pytest.raises(BadMessage, match="2 names but 1 positions"):
        measurement(msg, "strings", 0)
