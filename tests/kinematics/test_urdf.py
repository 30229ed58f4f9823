"""The URDF of a robot: it parses with yourdfpy, its links are the TF frames, its kinematics are the robot's."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from helpers import ROBOT
from iscr_fusion.errors import RobotDescriptionError
from iscr_fusion.kinematics.lie import pose_from_xyzrpy, so3_exp
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.kinematics.urdf import DISK_MARGIN, FrameTree, rpy_from_rotation, urdf_xml

yourdfpy = pytest.importorskip("yourdfpy")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # trimesh, inside yourdfpy


def load(text: str, tmp_path):
    f = tmp_path / "robot.urdf"
    f.write_text(text)
    u = yourdfpy.URDF.load(str(f), load_meshes=False, build_collision_scene_graph=True, load_collision_meshes=False)
    assert u.validate(), u._errors
    return u


@pytest.fixture
def state(iscr, rng):
    x = np.zeros(iscr.state_size)
    x[:3] = rng.uniform(-1.0, 1.0, 3)
    for s in iscr.segments:
        x[iscr.slices[s.name]] = rng.normal(0.0, 3.0, s.n_coeffs)
    return x


@pytest.mark.parametrize("disks", [21, 5])
def test_urdf_parses_and_its_links_are_the_frames(iscr, tmp_path, disks):
    u = load(urdf_xml(iscr, disks), tmp_path)
    tree = FrameTree(iscr, disks)
    assert list(u.link_map) == tree.names
    assert tree.names[0] == "base" and tree.names[-1] == "tip"
    assert tree.names[1:4] == ["j1_link", "j2_link", "j3_link"]
    assert tree.names[4:4 + disks] == [f"seg1_disk{k}" for k in range(disks)]
    kinds = [j.type for j in u.robot.joints]
    assert kinds == ["revolute"] * 3 + ["floating"] * (2 * disks) + ["fixed"]
    assert [(j.parent, j.child) for j in u.robot.joints] == tree.edges
    for j, e in zip(u.robot.joints[:3], iscr.joints):
        assert j.name == e.name
        assert np.allclose(j.axis, e.axis) and np.allclose(j.origin, e.origin, atol=1e-15)
        assert j.limit.lower == -np.pi and j.limit.upper == np.pi


def test_urdf_forward_kinematics_is_the_robots(iscr, tmp_path, state):
    """yourdfpy's FK with the joint angles and the floating joints at their URDF origins (straight
    segments) is Robot.backbone of the straight robot; with the floating joints' TF transforms
    composed along the URDF's tree, it is Robot.backbone of any state."""
    tree = FrameTree(iscr)
    u = load(urdf_xml(iscr), tmp_path)
    straight = state.copy()
    for s in iscr.segments:
        straight[iscr.slices[s.name]] = 0.0
    u.update_cfg({j.name: float(straight[iscr.slices[j.name].start]) for j in iscr.joints})
    disks = [f.name for f in tree.frames if f.kind == "floating"]
    W = np.stack([u.get_transform(name, "base") for name in disks])
    assert np.allclose(W, iscr.backbone(straight, tree.disks), atol=1e-12)
    assert np.allclose(u.get_transform("tip", "base"), iscr.tip(straight), atol=1e-12)

    # any state: revolute joints by yourdfpy (origin . rot(axis, q)), floating joints by their TF transform
    rel = dict(zip([c for _, c in tree.edges], tree.transforms(state)))
    world = {"base": np.eye(4)}
    for j in u.robot.joints:
        if j.type == "revolute":
            T, _ = u._forward_kinematics_joint(j, q=float(state[iscr.slices[j.name].start]))
            assert np.allclose(T, rel[j.child], atol=1e-14)  # /tf of a revolute joint is the URDF's
        elif j.type == "fixed":
            T = j.origin
        else:
            T = rel[j.child]
        world[j.child] = world[j.parent] @ T
    assert np.allclose(np.stack([world[n] for n in disks]), iscr.backbone(state, tree.disks), atol=1e-12)
    assert np.allclose(world["tip"], iscr.tip(state), atol=1e-12)
    assert np.allclose(tree.world(state)[1:4], np.stack([F for _, F in iscr.joint_frames(state)]), atol=1e-12)


def test_urdf_geometry(iscr, tmp_path):
    u = load(urdf_xml(iscr, 11), tmp_path)
    tree = FrameTree(iscr, 11)
    seg = iscr.segment("seg1")
    radius = max(p.routing.radius for p in seg.strings.paths + seg.tendons.paths)
    disk0 = u.link_map["seg1_disk0"]
    assert disk0.visuals[0].geometry.cylinder.radius == pytest.approx(DISK_MARGIN * radius)
    assert len(disk0.collisions) == 2  # the disk and the backbone cylinder to the next disk
    backbone = disk0.collisions[1]
    assert backbone.geometry.cylinder.length == pytest.approx(seg.length / 10)
    assert np.allclose(backbone.origin[:3, 3], [0, 0, seg.length / 20])
    last = u.link_map["seg1_disk10"]
    assert len(last.collisions) == 2  # the disk and the rigid offset to seg2 (origin z = 0.01)
    assert tree.names.count("tip") == 1 and u.link_map["tip"].visuals[0].geometry.sphere is not None
    base = u.link_map["base"]
    assert base.visuals[0].geometry.cylinder.length == pytest.approx(0.10)  # base to j1


def test_disk_frames_of_tf_are_the_backbone(iscr, state):
    tree = FrameTree(iscr)
    disks = [i for i, f in enumerate(tree.frames) if f.kind == "floating"]
    assert np.allclose(tree.world(state)[disks], iscr.backbone(state), atol=1e-13)
    W = tree.world(state, iscr.backbone(state))
    assert np.allclose(W, tree.world(state), atol=1e-13)
    T = tree.transforms(state)
    assert T.shape == (len(tree.frames) - 1, 4, 4)
    assert np.allclose(T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.eye(3), atol=1e-12)


def test_name_clash_and_too_few_disks_are_errors():
    d = yaml.safe_load(open(ROBOT))
    d["base_frame"] = "j1_link"
    with pytest.raises(RobotDescriptionError, match="two links would be named 'j1_link'"):
        FrameTree(Robot.from_dict(d))
    with pytest.raises(RobotDescriptionError, match="disks per segment must be an integer >= 2"):
        FrameTree(Robot.from_yaml(ROBOT), 1)


def test_rpy_inverts_pose_from_xyzrpy(rng):
    for rpy in [*rng.uniform(-3.0, 3.0, (50, 3)), [0.3, np.pi / 2, -0.4], [0.1, -np.pi / 2, 0.2]]:
        R = pose_from_xyzrpy(np.r_[0.0, 0.0, 0.0, rpy])[:3, :3]
        assert np.allclose(pose_from_xyzrpy(np.r_[0.0, 0.0, 0.0, rpy_from_rotation(R)])[:3, :3], R, atol=1e-9)
    R = so3_exp(np.array([0.0, 0.0, 0.0]))
    assert np.allclose(rpy_from_rotation(R), 0.0)
