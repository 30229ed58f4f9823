"""Estimate bags carry /tf and /robot_description: /tf round-trips through rosbags, its frames are the
URDF's links and compose to the estimate's backbone; the URDF is latched."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import ROBOT
from iscr_fusion.cli import main as cli
from iscr_fusion.errors import OutputError
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.propagate import propagate, strain_columns
from iscr_fusion.io.reader import read_estimates
from iscr_fusion.io.tf import write_urdf
from iscr_fusion.io.writer import write_simulation
from iscr_fusion.kinematics.lie import rotation_from_quaternion
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.kinematics.urdf import FrameTree, urdf_xml
from iscr_fusion.simulation.simulate import simulate


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("tf")
    write_simulation(simulate(Robot.from_yaml(ROBOT), duration=0.5, rate=20.0, seed=4), d / "rec")
    return d / "rec"


def read_tf(path: Path):
    from rosbags.highlevel import AnyReader
    tf, desc, conns = [], [], {}
    with AnyReader([path]) as r:
        for c in r.connections:
            conns[c.topic] = c
        for c, t, raw in r.messages(connections=[c for c in r.connections if c.topic in ("/tf", "/robot_description")]):
            msg = r.deserialize(raw, c.msgtype)
            (tf if c.topic == "/tf" else desc).append((t, msg))
    return tf, desc, conns


def as_matrix(tr) -> np.ndarray:
    T = np.eye(4)
    q = tr.rotation
    T[:3, :3] = rotation_from_quaternion(np.array([q.x, q.y, q.z, q.w]))
    T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
    return T


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_tf_in_estimate_bags_round_trips(recording, tmp_path, storage):
    out = tmp_path / ("est.bag" if storage == "ros1" else "est")
    assert cli(["track", str(recording), "--robot", ROBOT, "--out", str(out), "--storage", storage, "--quiet"]) == 0
    robot = Robot.from_yaml(ROBOT)
    tree = FrameTree(robot)
    est = read_estimates(out)
    tf, desc, conns = read_tf(out)
    assert conns["/tf"].msgtype == "tf2_msgs/msg/TFMessage"
    assert conns["/robot_description"].msgtype == "std_msgs/msg/String"
    assert len(desc) == 1 and desc[0][1].data == urdf_xml(robot) and desc[0][0] == est.t_ns[0]
    if storage == "ros1":
        assert conns["/robot_description"].ext.latching == 1
    else:
        qos = conns["/robot_description"].ext.offered_qos_profiles
        assert qos and qos[0].durability.name == "TRANSIENT_LOCAL" and qos[0].depth == 1
    assert [t for t, _ in tf] == est.t_ns.tolist()
    for (t, msg), backbone, tip, mean in zip(tf, est.backbone, est.tip, est.mean):
        edges = [(x.header.frame_id, x.child_frame_id) for x in msg.transforms]
        assert edges == tree.edges
        assert {x.header.stamp.sec * 10**9 + x.header.stamp.nanosec for x in msg.transforms} == {t}
        world = {"base": np.eye(4)}
        for x in msg.transforms:
            world[x.child_frame_id] = world[x.header.frame_id] @ as_matrix(x.transform)
        disks = [f.name for f in tree.frames if f.kind == "floating"]
        assert np.allclose(np.stack([world[n] for n in disks]), backbone, atol=1e-9)
        assert np.allclose(world["tip"], tip, atol=1e-9)
        # the modal backbone of the estimate's q, stretched by its axial strains (estimation.propagate)
        nq = robot.state_size
        (modal,) = propagate(robot, [t], [mean], [np.eye(len(mean))], nq, len(disks) // len(robot.segments),
                             strain=strain_columns(robot, StateLayout(robot).names))
        assert np.allclose(np.stack([world[n] for n in disks]), modal.backbone, atol=1e-9)
        assert not np.allclose(modal.backbone, robot.backbone(mean[:nq], len(disks) // len(robot.segments)), atol=1e-9)


def test_urdf_links_are_the_tf_frames(recording, tmp_path):
    yourdfpy = pytest.importorskip("yourdfpy")
    assert cli(["track", str(recording), "--robot", ROBOT, "--out", str(tmp_path / "est"), "--quiet"]) == 0
    tf, desc, _ = read_tf(tmp_path / "est")
    (tmp_path / "r.urdf").write_text(desc[0][1].data)
    u = yourdfpy.URDF.load(str(tmp_path / "r.urdf"), load_meshes=False, build_scene_graph=False)
    frames = {x.child_frame_id for x in tf[0][1].transforms} | {x.header.frame_id for x in tf[0][1].transforms}
    assert set(u.link_map) == frames
    assert {(j.parent, j.child) for j in u.robot.joints} == {(x.header.frame_id, x.child_frame_id)
                                                              for x in tf[0][1].transforms}


def test_write_urdf_is_atomic_and_refuses(tmp_path):
    robot = Robot.from_yaml(ROBOT)
    out = tmp_path / "r.urdf"
    text = write_urdf(robot, ROBOT, out)
    assert out.read_text() == text == urdf_xml(robot)
    with pytest.raises(OutputError, match="exists already"):
        write_urdf(robot, ROBOT, out)
    write_urdf(robot, ROBOT, out, disks=5, force=True)
    assert out.read_text() == urdf_xml(robot, 5)
    src = tmp_path / "robot.yaml"
    src.write_text(yaml.safe_dump(yaml.safe_load(open(ROBOT))))
    with pytest.raises(OutputError, match="would replace the input"):
        write_urdf(robot, src, src, force=True)
    with pytest.raises(OutputError, match="no such directory"):
        write_urdf(robot, ROBOT, tmp_path / "missing" / "r.urdf")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.urdf", "robot.yaml"]  # no partial file left


@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_tf_messages_encode_as_rosbags_serialises_them(iscr, tmp_path, storage):
    """The /tf bytes written from pose rows equal rosbags' serialisation of the same message
    (CDR and ROS 1, with the ROS 1 header sequence numbers)."""
    from iscr_fusion.conventions import TF
    from iscr_fusion.io.tf import TF_MESSAGE, tf_message
    from iscr_fusion.io.wire import encode_tf_message, matrices_to_poses
    from iscr_fusion.io.writer import BagWriter
    from iscr_fusion.kinematics.urdf import FrameTree
    tree = FrameTree(iscr, 5)
    rng = np.random.default_rng(3)
    q = rng.normal(scale=0.5, size=iscr.state_size)
    M = tree.transforms(q, None)
    with BagWriter(tmp_path / ("b.bag" if storage == "ros1" else "b"), storage) as w:
        seq0 = w.seq(TF)
        msg = tf_message(w, 1_700_000_000_123_456_789, tree.edges, M)
        ref = w.ts.serialize_ros1(msg, TF_MESSAGE) if storage == "ros1" else w.ts.serialize_cdr(msg, TF_MESSAGE)
        seqs = list(range(seq0 + 1, seq0 + 1 + len(tree.edges))) if storage == "ros1" else None
        got = encode_tf_message(1_700_000_000_123_456_789, tree.edges, matrices_to_poses(M), storage == "ros1", seqs)
    assert bytes(ref) == got


def test_tf_of_a_backbone_with_other_points_than_disks_is_stretched_too(recording, tmp_path):
    """With ``--points-per-segment`` other than the URDF's disks, /tf builds its disk frames itself:
    stretched by the axial strains like the estimate, so its tip frame is the estimate's tip."""
    out = tmp_path / "est"
    assert cli(["track", str(recording), "--robot", ROBOT, "--out", str(out), "--points-per-segment", "10",
                "--quiet"]) == 0
    est = read_estimates(out)
    tf, _, _ = read_tf(out)
    for (_, msg), tip in zip(tf, est.tip):
        world = {"base": np.eye(4)}
        for x in msg.transforms:
            world[x.child_frame_id] = world[x.header.frame_id] @ as_matrix(x.transform)
        assert np.allclose(world["tip"], tip, atol=1e-9)


@pytest.mark.parametrize("ros1", [False, True])
def test_tf_of_a_chunk_equals_tf_estimate_by_estimate(iscr, single, ros1):
    """TfWriter encodes the /tf of a chunk of estimates at once (batched frames, one byte array):
    the bytes of each are those of its own transforms encoded alone (which are rosbags', above),
    whether its backbone has the URDF's disks, has other points (its disks then computed, stretched
    by its strains), or it has no backbone; the batched frame tree equals the per-state one."""
    from iscr_fusion.estimation.propagate import strain_columns, stretched_frames
    from iscr_fusion.estimation.types import Estimate
    from iscr_fusion.io.tf import TfWriter
    from iscr_fusion.io.wire import encode_tf_message, matrices_to_poses
    rng = np.random.default_rng(8)
    for robot in (iscr, single):
        names = StateLayout(robot).names
        strain = tuple(strain_columns(robot, names))
        tfw = TfWriter(robot)
        tree, disks = tfw.tree, tfw.tree.disks
        chunk = []
        for k in range(9):
            x = rng.normal(scale=0.4, size=len(names))
            q = x[: robot.state_size]
            backbone = [robot.backbone(q, disks), robot.backbone(q, 5), np.zeros((0, 4, 4))][k % 3]
            chunk.append(Estimate(10**9 + k, x, np.eye(len(x)), np.eye(4), np.eye(6), backbone, strain=strain))
        t = np.array([e.t_ns for e in chunk], dtype=np.int64)
        seqs = np.arange(len(chunk) * len(tree.edges)).reshape(len(chunk), -1) + 7
        got = tfw.messages(chunk, t, ros1, seqs)
        for e, data, sq in zip(chunk, got, seqs):
            q = e.mean[: robot.state_size]
            if len(e.backbone) == disks * len(robot.segments):
                bb = e.backbone
            elif strain:
                bb = stretched_frames(robot, q, e.mean[[i for _, i in strain]], [j for j, _ in strain], disks)
            else:
                bb = None
            assert data == encode_tf_message(e.t_ns, tree.edges, matrices_to_poses(tree.transforms(q, bb)), ros1,
                                             sq.tolist())
        Q = np.stack([e.mean[: robot.state_size] for e in chunk])
        assert np.array_equal(tree.transforms(Q), np.stack([tree.transforms(q) for q in Q]))
        assert np.array_equal(tree.world(Q), np.stack([tree.world(q) for q in Q]))
