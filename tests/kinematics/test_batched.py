"""Batched kinematics (a leading axis of states) equals the per-state calls; the compiled
kernel's exponential and SE(3) left Jacobian equal those of ``lie``."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from helpers import ROBOTS
from iscr_fusion.kinematics.lie import se3_exp, se3_left_jacobian
from iscr_fusion.kinematics.robot import Robot


def mixed_robot() -> Robot:
    """The default robot with a 6th-order segment and unequal step counts (no stacked tips)."""
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    segs = [e for e in d["chain"] if e["type"] == "continuum"]
    segs[0]["magnus_order"] = 6
    segs[1]["magnus_steps"] = 10
    return Robot.from_dict(d)


def states(robot: Robot, rng: np.random.Generator, k: int) -> np.ndarray:
    scale = np.where([n in robot.joint_names for n in robot.state_names], 0.6, 5.0)
    X = rng.normal(size=(k, robot.state_size)) * scale
    X[0] = 0.0  # the straight robot: Taylor branches
    return X


@pytest.mark.parametrize("which", ["iscr", "single", "mixed"])
def test_batch_equals_one_state_at_a_time(which, iscr, single, rng):
    robot = {"iscr": iscr, "single": single, "mixed": mixed_robot()}[which]
    assert (robot._stack is None) == (which == "mixed")
    X = states(robot, rng, 7)
    T, J = robot.tip_and_jacobian(X)
    F, Jp = robot.backbone_and_jacobians(X, 11)
    assert T.shape == (7, 4, 4) and J.shape == (7, 6, robot.state_size)
    assert np.array_equal(robot.tip(X), T)
    for k, x in enumerate(X):
        t, j = robot.tip_and_jacobian(x)
        f, jp = robot.backbone_and_jacobians(x, 11)
        assert np.allclose(t, T[k], rtol=0, atol=1e-14) and np.allclose(j, J[k], rtol=0, atol=1e-13)
        assert np.allclose(f, F[k], rtol=0, atol=1e-14) and np.allclose(jp, Jp[k], rtol=0, atol=1e-13)
        assert np.allclose(robot.tip(x), t, rtol=0, atol=1e-15)
    X2 = X[:6].reshape(2, 3, -1)  # any leading shape
    assert np.allclose(robot.tip_and_jacobian(X2)[1], J[:6].reshape(2, 3, 6, -1), rtol=0, atol=1e-13)
    for seg in robot.segments:
        C = X[:, robot.slices[seg.name]]
        s = np.linspace(0, seg.length, 9)
        Fs, Js = seg.frames_and_jacobians(C, s)
        for k in range(len(C)):
            f, j = seg.frames_and_jacobians(C[k], s)
            assert np.allclose(f, Fs[k], rtol=0, atol=1e-14) and np.allclose(j, Js[k], rtol=0, atol=1e-13)


def test_compiled_exponential_and_left_jacobian_equal_lie(rng):
    from iscr_fusion.kinematics._compiled import _step
    for scale in (0.0, 1e-6, 5e-3, 0.3, 2.5):
        for _ in range(5):
            xi = rng.normal(size=6) * scale
            xi[3:] = rng.normal(size=3)
            R, V, Q = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
            p = np.empty(3)
            _step(xi, True, R, V, p, Q, np.empty((3, 3, 3)))
            T = se3_exp(xi)
            Jl = se3_left_jacobian(xi)
            assert np.allclose(R, T[:3, :3], rtol=0, atol=1e-14) and np.allclose(p, T[:3, 3], rtol=0, atol=1e-14)
            assert np.allclose(V, Jl[:3, :3], rtol=0, atol=1e-14) and np.allclose(Q, Jl[3:, :3], rtol=0, atol=1e-13)
