from __future__ import annotations

import numpy as np
import pytest

from helpers import central_difference as num_jac
from iscr_fusion.kinematics import lie


@pytest.mark.parametrize("scale", [0.0, 1e-7, 1e-3, 0.5, 2.5])
def test_so3_exp_log_round_trip(scale, rng):
    w = rng.normal(size=3)
    w = scale * w / np.linalg.norm(w)
    R = lie.so3_exp(w)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.allclose(lie.so3_log(R), w, atol=1e-12)


def test_so3_log_near_pi():
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    for t in (np.pi - 1e-6, np.pi - 1e-4, np.pi):
        w = lie.so3_log(lie.so3_exp(n * t))
        assert np.allclose(lie.so3_exp(w), lie.so3_exp(n * t), atol=1e-10)


@pytest.mark.parametrize("scale", [0.0, 1e-6, 0.3, 2.0])
def test_se3_exp_log_and_jacobians(scale, rng):
    xi = rng.normal(size=6)
    xi[:3] *= scale / np.linalg.norm(xi[:3])
    T = lie.se3_exp(xi)
    assert np.allclose(lie.se3_log(T), xi, atol=1e-10)
    # right Jacobian: exp(xi + d) = exp(xi) exp(J_r d)
    Jr = lie.se3_right_jacobian(xi)
    Jn = num_jac(lambda d: lie.se3_log(lie.se3_inv(T) @ lie.se3_exp(xi + d)), np.zeros(6))
    assert np.allclose(Jr, Jn, atol=1e-8)
    Jl = lie.se3_left_jacobian(xi)
    Jn = num_jac(lambda d: lie.se3_log(lie.se3_exp(xi + d) @ lie.se3_inv(T)), np.zeros(6))
    assert np.allclose(Jl, Jn, atol=1e-8)
    assert np.allclose(lie.se3_left_jacobian_inv(xi) @ Jl, np.eye(6), atol=1e-10)
    assert np.allclose(lie.se3_right_jacobian_inv(xi) @ Jr, np.eye(6), atol=1e-10)
    assert not np.isnan(Jr).any()


@pytest.mark.parametrize("scale", [0.0, 1e-6, 0.7])
def test_so3_jacobians(scale, rng):
    w = rng.normal(size=3)
    w *= scale / np.linalg.norm(w)
    R = lie.so3_exp(w)
    Jn = num_jac(lambda d: lie.so3_log(R.T @ lie.so3_exp(w + d)), np.zeros(3))
    assert np.allclose(lie.so3_right_jacobian(w), Jn, atol=1e-8)
    assert np.allclose(lie.so3_left_jacobian_inv(w) @ lie.so3_left_jacobian(w), np.eye(3), atol=1e-12)
    assert np.allclose(lie.so3_right_jacobian_inv(w) @ lie.so3_right_jacobian(w), np.eye(3), atol=1e-12)


def test_adjoint(rng):
    T = lie.se3_exp(rng.normal(size=6))
    xi = rng.normal(size=6)
    assert np.allclose(T @ lie.se3_hat(xi) @ lie.se3_inv(T), lie.se3_hat(lie.se3_adjoint(T) @ xi))
    eta = rng.normal(size=6)
    X, Y = lie.se3_hat(xi), lie.se3_hat(eta)
    assert np.allclose(lie.se3_hat(lie.se3_ad(xi) @ eta), X @ Y - Y @ X)


def test_quaternion_round_trip(rng):
    for _ in range(20):
        R = lie.so3_exp(rng.normal(size=3) * 2)
        q = lie.quaternion_xyzw(R)
        assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0
        assert np.allclose(lie.rotation_from_quaternion(q), R, atol=1e-12)


def test_pose_from_xyzrpy_is_urdf_order():
    T = lie.pose_from_xyzrpy([1, 2, 3, 0.1, 0.2, 0.3])
    Rx = lie.so3_exp([0.1, 0, 0]); Ry = lie.so3_exp([0, 0.2, 0]); Rz = lie.so3_exp([0, 0, 0.3])
    assert np.allclose(T[:3, :3], Rz @ Ry @ Rx) and np.allclose(T[:3, 3], [1, 2, 3])


def test_quaternion_of_a_stack_is_each_matrix_quaternion(rng):
    """A stack's quaternions equal each matrix's own (the same bits), in every branch of Shepperd's method (trace > 0, and R_00, R_11, R_22 largest), and keeps w >= 0."""
    near_pi = [lie.so3_exp(np.pi * 0.999 * a) for a in np.eye(3)]
    Rs = np.stack([lie.so3_exp(rng.normal(size=3) * s) for s in (0.1, 1.0, 3.0) for _ in range(20)] + near_pi
                  + [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])
    Q = lie.quaternion_xyzw(Rs)
    assert np.allclose(Q, np.stack([lie.quaternion_xyzw(R) for R in Rs]), rtol=0, atol=0)
    assert np.all(Q[:, 3] >= 0) and np.allclose(np.linalg.norm(Q, axis=1), 1.0)
    assert np.allclose(lie.rotation_from_quaternion(Q), Rs, atol=1e-12)
    assert lie.quaternion_xyzw(Rs.reshape(-1, 2, 3, 3) if len(Rs) % 2 == 0 else Rs[:-1].reshape(-1, 2, 3, 3)).shape[-1] == 4
