"""Compiled (numba) kernels of the kinematics: Magnus steps, backbone frames, tip Jacobians.

These are the one implementation of the product of exponentials along a segment, of its body
Jacobian, of the robot's tip Jacobian and of the path-length readings;
:mod:`iscr_fusion.kinematics.magnus`, :class:`~iscr_fusion.kinematics.robot.Robot` and
:func:`~iscr_fusion.kinematics.routing.path_readings` call them for one state or for a batch of
states (a loop over the batch inside the kernel).  The maths is that of those modules' docstrings:

* 4th-order Magnus step (two Gauss nodes, ``u = B(s) c``, ``k = sqrt(3)/12 h^2``):
  ``omega = h/2 (u1 + u2) + k u1 x u2``, ``v = h e3 + k (u1 - u2) x e3``, and its exact
  derivative in ``c`` (the 6th-order step is formed in numpy by
  :func:`~iscr_fusion.kinematics.magnus.magnus_steps` and passed in).
* ``exp(Omega)`` with ``Omega = [w; v]``, ``theta = |w|``, ``W = hat(w)``:
  ``R = I + a W + b W^2``, ``V = J_l(w) = I + b W + c W^2``, ``p = V v`` with
  ``a = sin t / t``, ``b = (1 - cos t) / t^2``, ``c = (t - sin t) / t^3`` (Taylor series below
  1e-4 rad, as :mod:`iscr_fusion.kinematics.lie`).
* Prefix products ``T_{k+1} = T_k exp(Omega_k)``; the spatial Jacobian
  ``S_{k+1} = S_k + Ad(T_k) J_l(Omega_k) dOmega_k`` with the SE(3) left Jacobian
  ``[[V, 0], [Q, V]]`` (Barfoot's ``Q``, Taylor series below 1e-2 rad as
  :func:`~iscr_fusion.kinematics.lie.q_coefficients`); a query point off the uniform grid adds
  one partial step; the body Jacobian of a frame ``(R, p)`` is ``[[R^T, 0], [-R^T hat(p), R^T]] S``.
* Tip Jacobian of the chain: an element ending at world frame ``(R, p)`` with body Jacobian
  ``[J_w; J_v]`` moves the tip by ``dtheta = R J_w`` and ``dp = R J_v + (R J_w) x (p_tip - p)``.
* Path readings (seed eqs. 4 and 6): ``w_q = W0_q + G_q c`` at the quadrature nodes,
  ``z = sum_q weights_q |w_q| - l(0)``, ``dz/dc = sum_q weights_q (w_q / |w_q|)^T G_q``.

The numba compile cache is kept on disk in a folder of the user's own (``$NUMBA_CACHE_DIR``, else
``$XDG_CACHE_HOME/iscr-fusion/numba`` or ``~/.cache/iscr-fusion/numba``), trusted only when no one
else may write to it, and rebuilt when damaged (:mod:`~iscr_fusion.kinematics._kernel_cache`):
only the first run on a machine compiles (``benchmarks/`` shows the time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numba
import numpy as np

from .._typing import Array, IntArray
from ._kernel_cache import cached

SMALL = 1e-4
"""Below this angle [rad] the exponential's coefficients use their Taylor series (as ``lie``)."""
Q_SMALL = 1e-2
"""Below this angle [rad] the coefficients of ``Q`` use their Taylor series (as ``lie.q_coefficients``)."""
SQRT3_12 = math.sqrt(3.0) / 12.0


def _jit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` compiled by numba (no GIL), cached on disk by :func:`~iscr_fusion.kinematics._kernel_cache.cached`."""
    return cast(Callable[..., Any], cached(numba.njit(nogil=True)(fn), fn))


@_jit
def _mul(A: Array, B: Array, out: Array) -> None:  # pragma: no cover - compiled
    """``out = A @ B`` for a 3x3 ``A`` and a 3xm ``B`` (explicit loops, no BLAS call)."""
    for i in range(3):
        for c in range(B.shape[1]):
            out[i, c] = A[i, 0] * B[0, c] + A[i, 1] * B[1, c] + A[i, 2] * B[2, c]


@_jit
def _mul4(A: Array, B: Array, out: Array) -> None:  # pragma: no cover - compiled
    """``out = A @ B`` for 4x4 homogeneous transforms (explicit loops, no BLAS call)."""
    for i in range(4):
        for c in range(4):
            out[i, c] = A[i, 0] * B[0, c] + A[i, 1] * B[1, c] + A[i, 2] * B[2, c] + A[i, 3] * B[3, c]


@_jit
def _hat(w0: float, w1: float, w2: float, out: Array) -> None:  # pragma: no cover - compiled
    out[0, 0], out[0, 1], out[0, 2] = 0.0, -w2, w1
    out[1, 0], out[1, 1], out[1, 2] = w2, 0.0, -w0
    out[2, 0], out[2, 1], out[2, 2] = -w1, w0, 0.0


@_jit
def _step(o: Array, with_q: bool, R: Array, V: Array, p: Array, Q: Array,
          work: Array) -> None:  # pragma: no cover - compiled
    """``R = exp(W)``, ``V = J_l(w)``, ``p = V v`` and (``with_q``) ``Q(w, v)`` of one twist ``o``;
    ``work`` is (3, 3, 3) scratch."""
    w0, w1, w2, v0, v1, v2 = o[0], o[1], o[2], o[3], o[4], o[5]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t < SMALL:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        c = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    else:
        st, ct = math.sin(t), math.cos(t)
        a = st / t
        b = (1.0 - ct) / (t * t)
        c = (t - st) / (t * t * t)
    W, W2 = work[0], work[1]
    _hat(w0, w1, w2, W)
    _mul(W, W, W2)
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            R[i, j] = e + a * W[i, j] + b * W2[i, j]
            V[i, j] = e + b * W[i, j] + c * W2[i, j]
    for i in range(3):
        p[i] = V[i, 0] * v0 + V[i, 1] * v1 + V[i, 2] * v2
    if not with_q:
        return
    if t < Q_SMALL:
        t4 = t2 * t2
        c1 = 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0
        c2 = 1.0 / 24.0 - t2 / 720.0 + t4 / 40320.0
        c3 = 1.0 / 120.0 - t2 / 2520.0 + t4 / 120960.0
    else:
        st, ct = math.sin(t), math.cos(t)
        c1 = (t - st) / t ** 3
        c2 = (t * t + 2.0 * ct - 2.0) / (2.0 * t ** 4)
        c3 = (2.0 * t - 3.0 * st + t * ct) / (2.0 * t ** 5)
    # Q = V/2 + c1 (W V + V W + W V W) + c2 (W^2 V + V W^2 - 3 W V W) + c3 (W V W^2 + W^2 V W), V = hat(v),
    # with hat(a) hat(b) = b a^T - (a.b) I and w^T W = 0:  W V W = -d W, W^2 V = u w^T - d W,
    # V W^2 = -w u^T - d W, W V W^2 = W^2 V W = -d W^2 for d = w.v, u = w x v, so
    # Q = V/2 + c1 (v w^T + w v^T - 2 d I - d W) + c2 (u w^T - w u^T + d W) - 2 c3 d W^2
    d = w0 * v0 + w1 * v1 + w2 * v2
    u0, u1, u2 = w1 * v2 - w2 * v1, w2 * v0 - w0 * v2, w0 * v1 - w1 * v0
    wv = (w0, w1, w2)
    vv = (v0, v1, v2)
    uu = (u0, u1, u2)
    Vh = work[2]
    _hat(v0, v1, v2, Vh)
    for i in range(3):
        for j in range(3):
            diag = 2.0 * d if i == j else 0.0
            Q[i, j] = (0.5 * Vh[i, j] + c1 * (vv[i] * wv[j] + wv[i] * vv[j] - diag - d * W[i, j])
                       + c2 * (uu[i] * wv[j] - wv[i] * uu[j] + d * W[i, j]) - 2.0 * c3 * d * W2[i, j])


@_jit
def _order4(nodes_basis: Array, h: Array, c: Array, jacobian: bool, omega: Array,
            d_omega: Array) -> None:  # pragma: no cover - compiled
    """4th-order Magnus steps of one segment: ``omega`` (K, 6) and ``d_omega`` (K, 6, n) for ``c`` (n,)."""
    n = c.shape[0]
    for k in range(h.shape[0]):
        B1, B2 = nodes_basis[k, 0], nodes_basis[k, 1]
        u1 = np.zeros(3)
        u2 = np.zeros(3)
        for i in range(3):
            for m in range(n):
                u1[i] += B1[i, m] * c[m]
                u2[i] += B2[i, m] * c[m]
        hk = h[k]
        kk = SQRT3_12 * hk * hk
        omega[k, 0] = 0.5 * hk * (u1[0] + u2[0]) + kk * (u1[1] * u2[2] - u1[2] * u2[1])
        omega[k, 1] = 0.5 * hk * (u1[1] + u2[1]) + kk * (u1[2] * u2[0] - u1[0] * u2[2])
        omega[k, 2] = 0.5 * hk * (u1[2] + u2[2]) + kk * (u1[0] * u2[1] - u1[1] * u2[0])
        omega[k, 3] = kk * (u1[1] - u2[1])
        omega[k, 4] = -kk * (u1[0] - u2[0])
        omega[k, 5] = hk
        if jacobian:
            for m in range(n):
                # d/dc of u1 x u2 = hat(u1) B2 - hat(u2) B1, column m
                b1x, b1y, b1z = B1[0, m], B1[1, m], B1[2, m]
                b2x, b2y, b2z = B2[0, m], B2[1, m], B2[2, m]
                d_omega[k, 0, m] = 0.5 * hk * (b1x + b2x) + kk * (
                    (u1[1] * b2z - u1[2] * b2y) - (u2[1] * b1z - u2[2] * b1y))
                d_omega[k, 1, m] = 0.5 * hk * (b1y + b2y) + kk * (
                    (u1[2] * b2x - u1[0] * b2z) - (u2[2] * b1x - u2[0] * b1z))
                d_omega[k, 2, m] = 0.5 * hk * (b1z + b2z) + kk * (
                    (u1[0] * b2y - u1[1] * b2x) - (u2[0] * b1y - u2[1] * b1x))
                d_omega[k, 3, m] = kk * (b1y - b2y)
                d_omega[k, 4, m] = -kk * (b1x - b2x)
                d_omega[k, 5, m] = 0.0


@_jit
def _frames_one(omega: Array, d_omega: Array, step_start: IntArray, K: int, query_edge: IntArray,
                query_branch: IntArray, jacobian: bool, frames: Array, J: Array) -> None:  # pragma: no cover
    """Frames (n_q, 4, 4) and body Jacobians (n_q, 6, n) of one state from its steps (see the module)."""
    n_steps = omega.shape[0]
    n = J.shape[2]
    Rs = np.empty((n_steps, 3, 3))
    Vs = np.empty((n_steps, 3, 3))
    ps = np.empty((n_steps, 3))
    Qs = np.empty((n_steps, 3, 3))
    work = np.empty((3, 3, 3))
    TR = np.empty((K + 1, 3, 3))
    Tp = np.empty((K + 1, 3))
    for j in range(n_steps):
        _step(omega[j], jacobian, Rs[j], Vs[j], ps[j], Qs[j], work)
    TR[0] = 0.0
    TR[0, 0, 0] = TR[0, 1, 1] = TR[0, 2, 2] = 1.0
    Tp[0] = 0.0
    for k in range(K):  # T_{k+1} = T_k exp(Omega_k)
        _mul(TR[k], Rs[k], TR[k + 1])
        for i in range(3):
            Tp[k + 1, i] = TR[k, i, 0] * ps[k, 0] + TR[k, i, 1] * ps[k, 1] + TR[k, i, 2] * ps[k, 2] + Tp[k, i]
    contrib = np.empty((n_steps, 6, n))
    S = np.empty((K + 1, 6, n))
    if jacobian:
        top = np.empty((3, n))
        bot = np.empty((3, n))
        tmp = np.empty((3, n))
        st = np.empty((3, n))
        for j in range(n_steps):  # Ad(T_s) J_l(Omega_j) dOmega_j, T_s the frame where step j starts
            s = step_start[j]
            _mul(Vs[j], d_omega[j, :3], top)
            _mul(Qs[j], d_omega[j, :3], bot)
            _mul(Vs[j], d_omega[j, 3:], tmp)
            for i in range(3):
                for c in range(n):
                    bot[i, c] += tmp[i, c]
            _mul(TR[s], top, st)
            _mul(TR[s], bot, tmp)
            px, py, pz = Tp[s, 0], Tp[s, 1], Tp[s, 2]
            for c in range(n):
                contrib[j, 0, c] = st[0, c]
                contrib[j, 1, c] = st[1, c]
                contrib[j, 2, c] = st[2, c]
                contrib[j, 3, c] = py * st[2, c] - pz * st[1, c] + tmp[0, c]
                contrib[j, 4, c] = pz * st[0, c] - px * st[2, c] + tmp[1, c]
                contrib[j, 5, c] = px * st[1, c] - py * st[0, c] + tmp[2, c]
        S[0] = 0.0
        for k in range(K):
            for i in range(6):
                for c in range(n):
                    S[k + 1, i, c] = S[k, i, c] + contrib[k, i, c]
    FR = np.empty((3, 3))
    Fp = np.empty(3)
    Rt = np.empty((3, 3))
    Sq = np.empty((6, n))
    a = np.empty((3, n))
    b = np.empty((3, n))
    for q in range(query_edge.shape[0]):
        e = query_edge[q]
        br = query_branch[q]
        if br >= 0:
            _mul(TR[e], Rs[br], FR)
            for i in range(3):
                Fp[i] = TR[e, i, 0] * ps[br, 0] + TR[e, i, 1] * ps[br, 1] + TR[e, i, 2] * ps[br, 2] + Tp[e, i]
        else:
            FR[:, :] = TR[e]
            Fp[:] = Tp[e]
        frames[q, :3, :3] = FR
        frames[q, :3, 3] = Fp
        frames[q, 3, :3] = 0.0
        frames[q, 3, 3] = 1.0
        if not jacobian:
            continue
        for i in range(6):
            for c in range(n):
                Sq[i, c] = S[e, i, c] + (contrib[br, i, c] if br >= 0 else 0.0)
        for i in range(3):
            for j in range(3):
                Rt[i, j] = FR[j, i]
        _mul(Rt, Sq[:3], a)
        for c in range(n):
            a0, a1, a2 = Sq[0, c], Sq[1, c], Sq[2, c]
            b[0, c] = Sq[3, c] - (Fp[1] * a2 - Fp[2] * a1)
            b[1, c] = Sq[4, c] - (Fp[2] * a0 - Fp[0] * a2)
            b[2, c] = Sq[5, c] - (Fp[0] * a1 - Fp[1] * a0)
        J[q, :3] = a
        _mul(Rt, b, a)
        J[q, 3:] = a


@_jit
def _frames_batch(omega: Array, d_omega: Array, step_start: IntArray, K: int, query_edge: IntArray,
                  query_branch: IntArray, jacobian: bool) -> tuple[Array, Array]:  # pragma: no cover
    n_batch = omega.shape[0]
    n = d_omega.shape[3] if jacobian else 0
    frames = np.empty((n_batch, query_edge.shape[0], 4, 4))
    J = np.zeros((n_batch, query_edge.shape[0], 6, n))
    for bi in range(n_batch):
        _frames_one(omega[bi], d_omega[bi] if jacobian else d_omega[0], step_start, K, query_edge, query_branch,
                    jacobian, frames[bi], J[bi])
    return frames, J


@_jit
def _frames4_batch(nodes_basis: Array, h: Array, C: Array, step_start: IntArray, K: int, query_edge: IntArray,
                   query_branch: IntArray, jacobian: bool) -> tuple[Array, Array]:  # pragma: no cover
    n_batch, n = C.shape
    n_steps = h.shape[0]
    frames = np.empty((n_batch, query_edge.shape[0], 4, 4))
    J = np.zeros((n_batch, query_edge.shape[0], 6, n if jacobian else 0))
    omega = np.empty((n_steps, 6))
    d_omega = np.empty((n_steps, 6, n))
    for bi in range(n_batch):
        _order4(nodes_basis, h, C[bi], jacobian, omega, d_omega)
        _frames_one(omega, d_omega, step_start, K, query_edge, query_branch, jacobian, frames[bi], J[bi])
    return frames, J


@_jit
def _omega4_batch(nodes_basis: Array, h: Array, C: Array, jacobian: bool) -> tuple[Array, Array]:  # pragma: no cover
    n_batch, n = C.shape
    omega = np.empty((n_batch, h.shape[0], 6))
    d_omega = np.zeros((n_batch, h.shape[0], 6, n if jacobian else 0))
    scratch = np.empty((h.shape[0], 6, n))
    for bi in range(n_batch):
        _order4(nodes_basis, h, C[bi], jacobian, omega[bi], scratch)
        if jacobian:
            d_omega[bi] = scratch
    return omega, d_omega


@_jit
def _tips4_batch(nodes_basis: Array, h: Array, C: Array, jacobian: bool) -> tuple[Array, Array]:  # pragma: no cover
    """Tips (B, S, 4, 4) and body Jacobians (B, S, 6, n) of S stacked order-4 segments (K uniform steps)."""
    n_batch, n_seg, n = C.shape
    K = h.shape[1]
    start = np.arange(K)
    edge = np.full(1, K)
    branch = np.full(1, -1)
    frames = np.empty((n_batch, n_seg, 1, 4, 4))
    J = np.zeros((n_batch, n_seg, 1, 6, n if jacobian else 0))
    omega = np.empty((K, 6))
    d_omega = np.empty((K, 6, n))
    for bi in range(n_batch):
        for si in range(n_seg):
            _order4(nodes_basis[si], h[si], C[bi, si], jacobian, omega, d_omega)
            _frames_one(omega, d_omega, start, K, edge, branch, jacobian, frames[bi, si], J[bi, si])
    return frames[:, :, 0], J[:, :, 0]


@_jit
def _chain(X: Array, kinds: IntArray, origins: Array, axes: Array, starts: IntArray, sizes: IntArray, seg_F: Array,
           seg_J: Array, jacobian: bool, points: bool) -> tuple[Array, Array, Array, Array]:  # pragma: no cover
    """The chain of revolute joints and segments for states ``X`` (B, n).

    ``kinds`` 0 revolute, 1 segment; ``seg_F`` (B, S, Q, 4, 4) and ``seg_J`` (B, S, Q, 6, n_max)
    every segment's frames and body Jacobians at its Q query points in its base frame (the last
    query at ``s = L``).  Returns the tip frame (B, 4, 4) and tip Jacobian ``[dp; dtheta]``
    (B, 6, n), and with ``points`` the world frames (B, S * Q, 4, 4) and position Jacobians
    (B, S * Q, 3, n) of every query point.  Element ``u`` ending at world ``(R_u, p_u)`` with end
    body Jacobian ``[J_w; J_v]`` moves the world by the spatial twist
    ``zeta_u = [R_u J_w; hat(p_u) R_u J_w + R_u J_v]``, a downstream point ``p`` by
    ``dp = zeta_v - p x zeta_w``, ``dtheta = zeta_w``; a segment's own point ``(R, p)`` by
    ``dp = R J_v``, ``dtheta = R J_w``.
    """
    n_batch, n = X.shape
    n_el = kinds.shape[0]
    n_seg, n_q = seg_F.shape[1], seg_F.shape[2]
    T = np.empty((n_batch, 4, 4))
    J = np.zeros((n_batch, 6, n if jacobian else 0))
    PF = np.empty((n_batch, n_seg * n_q if points else 0, 4, 4))
    PJ = np.zeros((n_batch, n_seg * n_q if points and jacobian else 0, 3, n))
    W = np.empty((4, 4))
    local = np.empty((4, 4))
    tmp = np.empty((4, 4))
    base = np.empty((4, 4))
    Kx = np.empty((3, 3))
    K2 = np.empty((3, 3))
    zeta = np.zeros((6, n))  # spatial twists of every element so far, in their state columns
    for bi in range(n_batch):
        W[:, :] = 0.0
        W[0, 0] = W[1, 1] = W[2, 2] = W[3, 3] = 1.0
        if jacobian:
            zeta[:, :] = 0.0
        si = 0
        for e in range(n_el):
            c0, m = starts[e], sizes[e]
            if kinds[e] == 0:
                th = X[bi, c0]
                _hat(axes[e, 0], axes[e, 1], axes[e, 2], Kx)
                _mul(Kx, Kx, K2)
                sn, c1 = math.sin(th), 1.0 - math.cos(th)
                local[:, :] = 0.0
                for i in range(3):
                    for j in range(3):
                        local[i, j] = (1.0 if i == j else 0.0) + sn * Kx[i, j] + c1 * K2[i, j]
                local[3, 3] = 1.0
                _mul4(origins[e], local, tmp)
                _mul4(W, tmp, local)
                W[:, :] = local
                if jacobian:  # zeta = Ad(W) [a; 0] = [R a; p x R a]
                    a0 = W[0, 0] * axes[e, 0] + W[0, 1] * axes[e, 1] + W[0, 2] * axes[e, 2]
                    a1 = W[1, 0] * axes[e, 0] + W[1, 1] * axes[e, 1] + W[1, 2] * axes[e, 2]
                    a2 = W[2, 0] * axes[e, 0] + W[2, 1] * axes[e, 1] + W[2, 2] * axes[e, 2]
                    zeta[0, c0], zeta[1, c0], zeta[2, c0] = a0, a1, a2
                    zeta[3, c0] = W[1, 3] * a2 - W[2, 3] * a1
                    zeta[4, c0] = W[2, 3] * a0 - W[0, 3] * a2
                    zeta[5, c0] = W[0, 3] * a1 - W[1, 3] * a0
                continue
            _mul4(W, origins[e], base)
            for q in range(n_q if points else 0):
                pf = PF[bi, si * n_q + q]
                _mul4(base, seg_F[bi, si, q], pf)
                if jacobian:
                    pj = PJ[bi, si * n_q + q]
                    px, py, pz = pf[0, 3], pf[1, 3], pf[2, 3]
                    for cc in range(c0):  # upstream: dp = zeta_v - p x zeta_w
                        w0, w1, w2 = zeta[0, cc], zeta[1, cc], zeta[2, cc]
                        pj[0, cc] = zeta[3, cc] - (py * w2 - pz * w1)
                        pj[1, cc] = zeta[4, cc] - (pz * w0 - px * w2)
                        pj[2, cc] = zeta[5, cc] - (px * w1 - py * w0)
                    Jq = seg_J[bi, si, q]
                    for cc in range(m):  # own coefficients: dp = R J_v
                        for i in range(3):
                            pj[i, c0 + cc] = pf[i, 0] * Jq[3, cc] + pf[i, 1] * Jq[4, cc] + pf[i, 2] * Jq[5, cc]
            _mul4(base, seg_F[bi, si, n_q - 1], W)
            if jacobian:  # zeta of the segment's end: [R J_w; p x R J_w + R J_v]
                Je = seg_J[bi, si, n_q - 1]
                for cc in range(m):
                    r0 = W[0, 0] * Je[0, cc] + W[0, 1] * Je[1, cc] + W[0, 2] * Je[2, cc]
                    r1 = W[1, 0] * Je[0, cc] + W[1, 1] * Je[1, cc] + W[1, 2] * Je[2, cc]
                    r2 = W[2, 0] * Je[0, cc] + W[2, 1] * Je[1, cc] + W[2, 2] * Je[2, cc]
                    v0 = W[0, 0] * Je[3, cc] + W[0, 1] * Je[4, cc] + W[0, 2] * Je[5, cc]
                    v1 = W[1, 0] * Je[3, cc] + W[1, 1] * Je[4, cc] + W[1, 2] * Je[5, cc]
                    v2 = W[2, 0] * Je[3, cc] + W[2, 1] * Je[4, cc] + W[2, 2] * Je[5, cc]
                    zeta[0, c0 + cc], zeta[1, c0 + cc], zeta[2, c0 + cc] = r0, r1, r2
                    zeta[3, c0 + cc] = W[1, 3] * r2 - W[2, 3] * r1 + v0
                    zeta[4, c0 + cc] = W[2, 3] * r0 - W[0, 3] * r2 + v1
                    zeta[5, c0 + cc] = W[0, 3] * r1 - W[1, 3] * r0 + v2
            si += 1
        T[bi] = W
        if jacobian:  # the tip is downstream of every element
            px, py, pz = W[0, 3], W[1, 3], W[2, 3]
            for cc in range(n):
                w0, w1, w2 = zeta[0, cc], zeta[1, cc], zeta[2, cc]
                J[bi, 0, cc] = zeta[3, cc] - (py * w2 - pz * w1)
                J[bi, 1, cc] = zeta[4, cc] - (pz * w0 - px * w2)
                J[bi, 2, cc] = zeta[5, cc] - (px * w1 - py * w0)
                J[bi, 3, cc], J[bi, 4, cc], J[bi, 5, cc] = w0, w1, w2
    return T, J, PF, PJ


@_jit
def _readings(W0: Array, G: Array, weights: Array, starts: IntArray, lengths0: Array, C: Array,
              jacobian: bool) -> tuple[Array, Array]:  # pragma: no cover - compiled
    """Readings (B, P) and Jacobians (B, P, n) of P paths (nodes ``starts[p]:starts[p + 1]``)."""
    n_batch, n = C.shape
    P = starts.shape[0] - 1
    z = np.empty((n_batch, P))
    J = np.zeros((n_batch, P, n if jacobian else 0))
    w = np.empty(3)
    for bi in range(n_batch):
        c = C[bi]
        for p in range(P):
            acc = 0.0
            for q in range(starts[p], starts[p + 1]):
                for i in range(3):
                    v = W0[q, i]
                    for k in range(n):
                        v += G[q, i, k] * c[k]
                    w[i] = v
                norm = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
                acc += weights[q] * norm
                if jacobian:
                    s = weights[q] / norm
                    for k in range(n):
                        J[bi, p, k] += s * (w[0] * G[q, 0, k] + w[1] * G[q, 1, k] + w[2] * G[q, 2, k])
            z[bi, p] = acc - lengths0[p]
    return z, J


# ----------------------------------------------------------------------------- typed entry points


def frames_from_steps(omega: Array, d_omega: Array | None, step_start: IntArray, n_uniform: int,
                      query_edge: IntArray, query_branch: IntArray) -> tuple[Array, Array | None]:
    """Frames (B, n_q, 4, 4) and, when ``d_omega`` is given, body Jacobians (B, n_q, 6, n) from the
    step twists ``omega`` (B, n_steps, 6) and ``d_omega`` (B, n_steps, 6, n): uniform steps first,
    then the partial ones (see :class:`~iscr_fusion.kinematics.magnus.MagnusGrid`)."""
    jac = d_omega is not None
    dO = np.ascontiguousarray(d_omega, dtype=float) if d_omega is not None else np.zeros((1, 1, 6, 0))
    frames, J = _frames_batch(np.ascontiguousarray(omega, dtype=float), dO, step_start, int(n_uniform),
                              query_edge, query_branch, jac)
    return frames, (J if jac else None)


def frames_order4(nodes_basis: Array, h: Array, C: Array, step_start: IntArray, n_uniform: int,
                  query_edge: IntArray, query_branch: IntArray, jacobian: bool) -> tuple[Array, Array | None]:
    """:func:`frames_from_steps` with the 4th-order steps formed in the kernel, for coefficients ``C`` (B, n)."""
    frames, J = _frames4_batch(nodes_basis, h, np.ascontiguousarray(C, dtype=float), step_start, int(n_uniform),
                               query_edge, query_branch, jacobian)
    return frames, (J if jacobian else None)


def steps_order4(nodes_basis: Array, h: Array, C: Array, jacobian: bool) -> tuple[Array, Array | None]:
    """4th-order Magnus steps ``Omega`` (B, K, 6) and ``dOmega/dc`` (B, K, 6, n) for ``C`` (B, n)."""
    omega, dO = _omega4_batch(nodes_basis, h, np.ascontiguousarray(C, dtype=float), jacobian)
    return omega, (dO if jacobian else None)


def tips_order4(nodes_basis: Array, h: Array, C: Array, jacobian: bool) -> tuple[Array, Array | None]:
    """Tips (B, S, 4, 4) and body Jacobians (B, S, 6, n) of stacked order-4 segments, ``C`` (B, S, n)."""
    T, J = _tips4_batch(nodes_basis, h, np.ascontiguousarray(C, dtype=float), jacobian)
    return T, (J if jacobian else None)


def chain(X: Array, kinds: IntArray, origins: Array, axes: Array, starts: IntArray, sizes: IntArray, seg_F: Array,
          seg_J: Array | None, points: bool) -> tuple[Array, Array | None, Array | None, Array | None]:
    """Tip frames (B, 4, 4), tip Jacobians (B, 6, n) (when ``seg_J`` is given) and, with ``points``,
    the world frames (B, P, 4, 4) and position Jacobians (B, P, 3, n) of the segments' query points."""
    jac = seg_J is not None
    sJ = np.ascontiguousarray(seg_J, dtype=float) if seg_J is not None else np.zeros((1, 1, 1, 6, 0))
    T, J, PF, PJ = _chain(np.ascontiguousarray(X, dtype=float), kinds, origins, axes, starts, sizes,
                          np.ascontiguousarray(seg_F, dtype=float), sJ, jac, points)
    return T, (J if jac else None), (PF if points else None), (PJ if points and jac else None)


def readings(W0: Array, G: Array, weights: Array, starts: IntArray, lengths0: Array, C: Array,
             jacobian: bool = True) -> tuple[Array, Array | None]:
    """Readings (B, P) and, if asked, their Jacobians (B, P, n) of the paths of ``starts`` for ``C`` (B, n)."""
    z, J = _readings(W0, G, weights, starts, lengths0, np.ascontiguousarray(C, dtype=float), jacobian)
    return z, (J if jacobian else None)
