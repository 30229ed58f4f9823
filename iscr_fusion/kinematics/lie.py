"""SO(3) and SE(3) tools: hat, exp, log, Jacobians (dexp), adjoints.

Conventions
-----------
A twist is ``xi = [omega; v]`` (rotation first, as in ``hat([u; e3])`` of
``datasets/README.md`` section 1), with ``hat(xi) = [[hat(omega), v], [0, 0]]``.  All functions
accept a leading batch of any shape, ``(..., 3)`` or ``(..., 6)``.

Near zero angle every coefficient switches to its Taylor series (as
pytransform3d does), so nothing is NaN at ``theta = 0``.

Jacobians
---------
The right Jacobian ``J_r`` satisfies, to first order in ``delta``,
``exp(xi + delta) = exp(xi) exp(J_r(xi) delta)``; the left Jacobian
``J_l(xi) = J_r(-xi)`` satisfies ``exp(xi + delta) = exp(J_l(xi) delta) exp(xi)``.

For SO(3), with ``theta = |omega|`` and ``W = hat(omega)``::

    J_l = I + (1 - cos t)/t^2 W + (t - sin t)/t^3 W^2

For SE(3) (Barfoot, "State Estimation for Robotics", eq. 7.86, reordered to
``[omega; v]``)::

    J_l = [[J_l(omega), 0], [Q(omega, v), J_l(omega)]]
"""

from __future__ import annotations

import numpy as np

from .._typing import Array

_SMALL = 1e-4  # below this angle [rad] the Taylor branches are used


_HAT = np.zeros((3, 9))  # hat(w) == (w @ _HAT).reshape(3, 3): one matrix product for any batch
_HAT[2, 1], _HAT[1, 2], _HAT[2, 3], _HAT[0, 5], _HAT[1, 6], _HAT[0, 7] = -1.0, 1.0, 1.0, -1.0, -1.0, 1.0


def hat(w: Array) -> Array:
    """Skew matrix ``hat(w)`` with ``hat(w) @ a = w x a``; ``w`` of shape (..., 3)."""
    w = np.asarray(w, dtype=float)
    return (w @ _HAT).reshape(w.shape[:-1] + (3, 3))


def cross(a: Array, b: Array) -> Array:
    """``a x b`` over the last axis, broadcasting (cheaper than ``np.cross`` on small arrays)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def vee(W: Array) -> Array:
    """Inverse of :func:`hat` (antisymmetric part of ``W``), shape (..., 3)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def _coefficients(theta: Array) -> tuple[Array, Array, Array]:
    """``a = sin t / t``, ``b = (1 - cos t)/t^2``, ``c = (t - sin t)/t^3`` with Taylor branches."""
    t2 = theta * theta
    small = theta < _SMALL
    ts = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(ts)) / ts**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def so3_exp(w: Array) -> Array:
    """Rotation matrix ``exp(hat(w)) = I + a W + b W^2`` (Rodrigues), shape (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    a, b, _ = _coefficients(theta)
    W = hat(w)
    W2 = W @ W
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * W2


def so3_log(R: Array) -> Array:
    """Rotation vector ``w`` with ``exp(hat(w)) = R``, ``|w| <= pi``, shape (..., 3).

    Uses the antisymmetric part away from ``pi`` and the symmetric part near ``pi``.
    """
    R = np.asarray(R, dtype=float)
    single = R.ndim == 2
    Rb = R.reshape(-1, 3, 3)
    out = np.empty((Rb.shape[0], 3))
    for i, Ri in enumerate(Rb):
        cos_t = np.clip((np.trace(Ri) - 1.0) / 2.0, -1.0, 1.0)
        theta = float(np.arccos(cos_t))
        v = vee(Ri)
        if theta < _SMALL:
            out[i] = v * (1.0 + theta * theta / 6.0)
        elif theta < np.pi - 1e-3:
            out[i] = v * theta / np.sin(theta)
        else:
            # near pi: n n^T = (sym(R) - cos t I) / (1 - cos t); the sign of n from vee(R)
            B = (0.5 * (Ri + Ri.T) - cos_t * np.eye(3)) / (1.0 - cos_t)
            k = int(np.argmax(np.diag(B)))
            n = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
            n /= np.linalg.norm(n)
            if np.dot(n, v) < 0:
                n = -n
            out[i] = n * theta
    return out[0] if single else out.reshape(R.shape[:-2] + (3,))


def so3_left_jacobian(w: Array) -> Array:
    """``J_l(w) = I + b W + c W^2`` for SO(3), shape (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    _, b, c = _coefficients(theta)
    W = hat(w)
    return np.eye(3) + b[..., None, None] * W + c[..., None, None] * (W @ W)


def so3_right_jacobian(w: Array) -> Array:
    """``J_r(w) = J_l(-w)`` for SO(3)."""
    return so3_left_jacobian(-np.asarray(w, dtype=float))


def so3_left_jacobian_inv(w: Array) -> Array:
    """``J_l(w)^-1 = I - W/2 + (1/t^2 - (1 + cos t)/(2 t sin t)) W^2``, Taylor ``1/12 + t^2/720``."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    small = theta < _SMALL
    ts = np.where(small, 1.0, theta)
    d = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        1.0 / ts**2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)),
    )
    W = hat(w)
    out: Array = np.eye(3) - 0.5 * W + d[..., None, None] * (W @ W)
    return out


def so3_right_jacobian_inv(w: Array) -> Array:
    """``J_r(w)^-1 = J_l(-w)^-1``."""
    return so3_left_jacobian_inv(-np.asarray(w, dtype=float))


# ----------------------------------------------------------------------------- SE(3)


def se3_hat(xi: Array) -> Array:
    """4x4 matrix ``hat([omega; v])``, shape (..., 4, 4)."""
    xi = np.asarray(xi, dtype=float)
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = hat(xi[..., :3])
    out[..., :3, 3] = xi[..., 3:]
    return out


def se3_vee(X: Array) -> Array:
    """Inverse of :func:`se3_hat`: ``[vee(X[:3,:3]); X[:3,3]]``."""
    X = np.asarray(X, dtype=float)
    return np.concatenate([vee(X[..., :3, :3]), X[..., :3, 3]], axis=-1)


def se3_exp(xi: Array) -> Array:
    """Homogeneous transform ``exp(hat(xi)) = [[exp(W), J_l(omega) v], [0, 1]]``."""
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    a, b, c = _coefficients(theta)
    W = hat(w)
    W2 = W @ W
    I = np.eye(3)
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = I + a[..., None, None] * W + b[..., None, None] * W2
    V = I + b[..., None, None] * W + c[..., None, None] * W2
    out[..., :3, 3] = np.einsum("...ij,...j->...i", V, v)
    out[..., 3, 3] = 1.0
    return out


def se3_inv(T: Array) -> Array:
    """Inverse of a homogeneous transform, ``[[R^T, -R^T p], [0, 1]]``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    out = np.zeros(T.shape)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def se3_log(T: Array) -> Array:
    """Twist ``xi`` with ``se3_exp(xi) = T``: ``omega = log(R)``, ``v = J_l(omega)^-1 p``."""
    T = np.asarray(T, dtype=float)
    w = so3_log(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(w), T[..., :3, 3])
    return np.concatenate([w, v], axis=-1)


def se3_adjoint(T: Array) -> Array:
    """Adjoint ``Ad_T = [[R, 0], [hat(p) R, R]]`` with ``T exp(xi) T^-1 = exp(Ad_T xi)``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = hat(p) @ R
    return out


def se3_ad(xi: Array) -> Array:
    """Small adjoint ``ad_xi = [[W, 0], [V, W]]``: ``ad_xi eta`` is the Lie bracket ``[xi, eta]``."""
    xi = np.asarray(xi, dtype=float)
    out = np.zeros(xi.shape[:-1] + (6, 6))
    W = hat(xi[..., :3])
    out[..., :3, :3] = W
    out[..., 3:, 3:] = W
    out[..., 3:, :3] = hat(xi[..., 3:])
    return out


def q_coefficients(theta: Array) -> tuple[Array, Array, Array]:
    """``c1 = (t - sin t)/t^3``, ``c2 = (t^2 + 2 cos t - 2)/(2 t^4)``, ``c3 = (2 t - 3 sin t + t cos t)/(2 t^5)``
    with Taylor branches below 1e-2 rad."""
    small = theta < 1e-2
    ts = np.where(small, 1.0, theta)
    t2 = theta * theta
    t4 = t2 * t2
    st, ct = np.sin(ts), np.cos(ts)
    c1 = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0, (ts - st) / ts**3)
    c2 = np.where(small, 1.0 / 24.0 - t2 / 720.0 + t4 / 40320.0, (ts**2 + 2.0 * ct - 2.0) / (2.0 * ts**4))
    c3 = np.where(small, 1.0 / 120.0 - t2 / 2520.0 + t4 / 120960.0, (2.0 * ts - 3.0 * st + ts * ct) / (2.0 * ts**5))
    return c1, c2, c3


def q_from_hats(W: Array, V: Array, theta: Array) -> Array:
    """Barfoot's ``Q`` from ``W = hat(omega)``, ``V = hat(v)`` and ``theta = |omega|`` (batched)."""
    c1, c2, c3 = q_coefficients(theta)
    WV = W @ V
    VW = V @ W
    WVW = WV @ W
    return (0.5 * V + c1[..., None, None] * (WV + VW + WVW)
            + c2[..., None, None] * (W @ WV + VW @ W - 3.0 * WVW)
            + c3[..., None, None] * (WVW @ W + W @ WVW))


def _q_matrix(w: Array, v: Array) -> Array:
    """Barfoot's ``Q(omega, v)`` (the lower-left block of the SE(3) left Jacobian).

    ``Q = 1/2 V + c1 (W V + V W + W V W) + c2 (W W V + V W W - 3 W V W)
    + c3 (W V W W + W W V W)`` with ``V = hat(v)``, ``W = hat(omega)`` and the coefficients
    of :func:`q_coefficients`.
    """
    return q_from_hats(hat(w), hat(v), np.linalg.norm(w, axis=-1))


def se3_left_jacobian(xi: Array) -> Array:
    """SE(3) left Jacobian ``[[J_l(omega), 0], [Q(omega, v), J_l(omega)]]``, shape (..., 6, 6)."""
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    Jl = so3_left_jacobian(w)
    out = np.zeros(xi.shape[:-1] + (6, 6))
    out[..., :3, :3] = Jl
    out[..., 3:, 3:] = Jl
    out[..., 3:, :3] = _q_matrix(w, v)
    return out


def se3_right_jacobian(xi: Array) -> Array:
    """SE(3) right Jacobian ``J_r(xi) = J_l(-xi)``: ``exp(xi + d) = exp(xi) exp(J_r d)``."""
    return se3_left_jacobian(-np.asarray(xi, dtype=float))


def se3_left_jacobian_inv(xi: Array) -> Array:
    """Inverse SE(3) left Jacobian ``[[Jl^-1, 0], [-Jl^-1 Q Jl^-1, Jl^-1]]``."""
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    Ji = so3_left_jacobian_inv(w)
    out = np.zeros(xi.shape[:-1] + (6, 6))
    out[..., :3, :3] = Ji
    out[..., 3:, 3:] = Ji
    out[..., 3:, :3] = -Ji @ _q_matrix(w, v) @ Ji
    return out


def se3_right_jacobian_inv(xi: Array) -> Array:
    """Inverse SE(3) right Jacobian, ``J_l(-xi)^-1``."""
    return se3_left_jacobian_inv(-np.asarray(xi, dtype=float))


def pose_from_xyzrpy(origin: Array) -> Array:
    """4x4 transform from URDF ``[x, y, z, roll, pitch, yaw]`` (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    x, y, z, r, p, yw = (float(o) for o in origin)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(yw), np.sin(yw)
    R = np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [x, y, z]
    return T


def quaternion_xyzw(R: Array) -> Array:
    """Unit quaternion ``[x, y, z, w]`` (``w >= 0``) of rotation matrices, shape (..., 4).

    Shepperd's method, vectorised: the branch of each matrix is chosen by its trace and
    diagonal (``tr > 0``; else the largest diagonal element), so the division is by the
    largest of ``4 w, 4 x, 4 y, 4 z``.
    """
    R = np.asarray(R, dtype=float)
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    case = np.where(tr > 0, 0, np.where((m00 > m11) & (m00 > m22), 1, np.where(m11 > m22, 2, 3)))
    d = np.stack([tr + 1.0, 1.0 + m00 - m11 - m22, 1.0 + m11 - m00 - m22, 1.0 + m22 - m00 - m11], axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(d, case[:, None], axis=1)[:, 0], 1e-300))
    a21, a12 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0]
    a10 = m[:, 1, 0] - m[:, 0, 1]
    b01, b02, b12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    q = np.empty((len(m), 4))
    c = case[:, None]
    q[:] = np.where(c == 0, np.stack([a21 / s, a12 / s, a10 / s, 0.25 * s], axis=-1),
                    np.where(c == 1, np.stack([0.25 * s, b01 / s, b02 / s, a21 / s], axis=-1),
                             np.where(c == 2, np.stack([b01 / s, 0.25 * s, b12 / s, a12 / s], axis=-1),
                                      np.stack([b02 / s, b12 / s, 0.25 * s, a10 / s], axis=-1))))
    q /= np.sqrt(q[:, None, :] @ q[:, :, None])[:, 0]  # the inner product np.linalg.norm takes of one q
    q[q[:, 3] < 0] *= -1.0
    return q[0] if R.ndim == 2 else q.reshape(R.shape[:-2] + (4,))


def rotation_from_quaternion(q: Array) -> Array:
    """Rotation matrix from a quaternion ``[x, y, z, w]`` (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out
