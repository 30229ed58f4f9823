"""Backbone frames by the Magnus expansion, with the analytic pose Jacobian.

The backbone obeys ``T'(s) = T(s) hat(xi(s))`` with the body twist ``xi(s) = [u(s); e3]``
(``datasets/README.md`` section 1).  On each step ``[s_k, s_k + h]`` the Magnus expansion gives
``T(s_k + h) = T(s_k) exp(Omega_k)``, a product of exponentials.

For ``Y' = A Y`` the Gauss–Legendre Magnus integrators are (Blanes, Casas & Ros)

* order 4, ``A_1, A_2`` at ``h (1/2 -+ sqrt(3)/6)``:
  ``Omega = h/2 (A_1 + A_2) + sqrt(3)/12 h^2 [A_2, A_1]``
* order 6, ``A_1, A_2, A_3`` at ``h (1/2 - sqrt(15)/10, 1/2, 1/2 + sqrt(15)/10)``:
  ``a1 = h A_2``, ``a2 = sqrt(15) h / 3 (A_3 - A_1)``, ``a3 = 10 h / 3 (A_3 - 2 A_2 + A_1)``,
  ``C1 = [a1, a2]``, ``C2 = -1/60 [a1, 2 a3 + C1]``,
  ``Omega = a1 + a3 / 12 + 1/240 [-20 a1 - a3 + C1, a2 + C2]``.

Our equation multiplies on the right; transposing it shows that the same formulas hold with
every bracket reversed, ``[X, Y] -> [Y, X]``.  In twist coordinates ``[X, Y] = ad_X Y``.

Pose Jacobian
-------------
With ``T_{k+1} = T_k exp(Omega_k)`` and ``exp(Omega + d) = exp(Omega) exp(J_r(Omega) d)``, the
spatial (segment-frame) twist Jacobian accumulates as
``S_{k+1} = S_k + Ad(T_{k+1}) J_r(Omega_k) dOmega_k/dc = S_k + Ad(T_k) J_l(Omega_k) dOmega_k/dc``
and the body twist Jacobian of
``T(s_j)`` is ``Ad(T_j^-1) S_j``: ``T(c + dc) = T(c) exp(hat(J_body dc))``.  ``dOmega/dc`` is
exact: the brackets are bilinear, so their derivatives follow by the product rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._typing import Array
from .basis import curvature_basis
from .lie import _coefficients, cross, hat, q_from_hats

_GAUSS = {
    4: np.array([0.5 - np.sqrt(3.0) / 6.0, 0.5 + np.sqrt(3.0) / 6.0]),
    6: np.array([0.5 - np.sqrt(15.0) / 10.0, 0.5, 0.5 + np.sqrt(15.0) / 10.0]),
}


def reversed_bracket(x: Array, y: Array) -> Array:
    """``[Y, X] = ad_Y X`` in twist coordinates ``[omega; v]`` (broadcasting over leading axes)."""
    wx, vx = x[..., :3], x[..., 3:]
    wy, vy = y[..., :3], y[..., 3:]
    return np.concatenate([cross(wy, wx), cross(wy, vx) - cross(wx, vy)], axis=-1)


def _br(x: tuple[Array, Array | None], y: tuple[Array, Array | None]) -> tuple[Array, Array | None]:
    """Reversed bracket of (value, derivative) pairs; derivatives are (K, n_c, 6)."""
    val = reversed_bracket(x[0], y[0])
    if x[1] is None or y[1] is None:
        return val, None
    der = reversed_bracket(x[1], y[0][:, None, :]) + reversed_bracket(x[0][:, None, :], y[1])
    return val, der


def _lin(*terms: tuple[float | Array, tuple[Array, Array | None]]) -> tuple[Array, Array | None]:
    """Linear combination ``sum a_i X_i`` of (value, derivative) pairs (``a_i`` scalar or (K,))."""
    val: Array = np.zeros(())
    der: Array = np.zeros(())
    has_der = all(t[1][1] is not None for t in terms)
    for coef, (v, d) in terms:
        a = np.asarray(coef, dtype=float)
        val = val + (a[..., None] if a.ndim else a) * v
        if has_der:
            assert d is not None
            der = der + (a[..., None, None] if a.ndim else a) * d
    return val, (der if has_der else None)


@dataclass(frozen=True)
class MagnusGrid:
    """A fixed uniform step grid on ``[0, L]`` plus one partial step per off-grid query point.

    The first ``n_uniform`` steps cover ``[0, L]`` uniformly; the frames at their edges do not
    depend on which points are queried.  A query point ``s_j`` inside a uniform step starting at
    edge ``k`` is reached by one extra Magnus step ``[s_k, s_j]`` (``query_branch[j] >= 0``
    indexes it); on an edge, ``query_branch[j] = -1``.
    """

    steps: Array  # (K + M,) step lengths: K uniform steps then M partial steps
    nodes_basis: Array  # (K + M, n_gauss, 3, n_c)
    n_uniform: int
    query_edge: Array  # (n_s,) start edge of each query
    query_branch: Array  # (n_s,) index into steps of the partial step, or -1
    order: int


def make_grid(length: float, modes: tuple[int, int, int], s: Array, steps: int, order: int) -> MagnusGrid:
    """Build the step grid for query points ``s`` [m]: ``steps`` uniform steps of Magnus ``order``."""
    if order not in _GAUSS:
        raise ValueError(f"Magnus order must be 4 or 6, not {order}")
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, length)
    h0 = length / steps
    pos = s / h0
    edge = np.clip(np.floor(pos + 1e-9).astype(int), 0, steps)
    on_edge = np.abs(pos - np.round(pos)) < 1e-9
    edge = np.where(on_edge, np.round(pos).astype(int), edge)
    starts = list(np.arange(steps) * h0)
    lengths = [h0] * steps
    branch = np.full(s.size, -1)
    for j in np.flatnonzero(~on_edge):
        branch[j] = len(lengths)
        starts.append(edge[j] * h0)
        lengths.append(s[j] - edge[j] * h0)
    starts_a, h = np.asarray(starts), np.asarray(lengths)
    tau = _GAUSS[order]
    nodes = starts_a[:, None] + h[:, None] * tau[None, :]
    B = curvature_basis(nodes.ravel(), length, modes).reshape(len(h), len(tau), 3, -1)
    return MagnusGrid(h, B, steps, edge, branch, order)


def magnus_steps(grid: MagnusGrid, c: Array, jacobian: bool) -> tuple[Array, Array | None]:
    """``Omega_k`` (K, 6) and, if asked, ``dOmega_k/dc`` (K, 6, n_c) for coefficients ``c``."""
    B = grid.nodes_basis
    K, n_g = B.shape[:2]
    h = grid.steps
    u = (B.reshape(-1, B.shape[-1]) @ c).reshape(K, n_g, 3)
    if grid.order == 4:
        # Omega = h/2 (A1 + A2) + k [A1, A2] with k = sqrt(3)/12 h^2 and A = [u; e3]:
        # omega = h/2 (u1 + u2) + k u1 x u2,  v = h e3 + k (u1 - u2) x e3
        u1, u2 = u[:, 0], u[:, 1]
        k = (np.sqrt(3.0) / 12.0) * h * h
        d = u1 - u2
        omega = np.empty((K, 6))
        omega[:, :3] = (0.5 * h)[:, None] * (u1 + u2) + k[:, None] * cross(u1, u2)
        omega[:, 3] = k * d[:, 1]
        omega[:, 4] = -k * d[:, 0]
        omega[:, 5] = h
        if not jacobian:
            return omega, None
        B1, B2 = B[:, 0], B[:, 1]
        dB = B1 - B2
        dO = np.zeros((K, 6, B.shape[-1]))
        dO[:, :3] = (0.5 * h)[:, None, None] * (B1 + B2) + k[:, None, None] * (
            hat(u1) @ B2 - hat(u2) @ B1)
        dO[:, 3] = k[:, None] * dB[:, 1]
        dO[:, 4] = -k[:, None] * dB[:, 0]
        return omega, dO
    A = np.concatenate([u, np.broadcast_to([0.0, 0.0, 1.0], u.shape)], axis=-1)  # (K, n_g, 6)
    dA = None
    if jacobian:
        dA = np.zeros((K, n_g, B.shape[-1], 6))
        dA[..., :3] = np.swapaxes(B, -1, -2)
    A1, A2, A3 = [(A[:, i], dA[:, i] if dA is not None else None) for i in range(n_g)]
    al1 = _lin((h, A2))
    al2 = _lin((np.sqrt(15.0) * h / 3.0, A3), (-np.sqrt(15.0) * h / 3.0, A1))
    al3 = _lin((10.0 * h / 3.0, A3), (-20.0 * h / 3.0, A2), (10.0 * h / 3.0, A1))
    C1 = _br(al1, al2)
    C2 = _lin((-1.0 / 60.0, _br(al1, _lin((2.0, al3), (1.0, C1)))))
    omega, d_omega = _lin((1.0, al1), (1.0 / 12.0, al3),
                          (1.0 / 240.0, _br(_lin((-20.0, al1), (-1.0, al3), (1.0, C1)), _lin((1.0, al2), (1.0, C2)))))
    return omega, (np.swapaxes(d_omega, -1, -2) if d_omega is not None else None)


def _exp_parts(omega: Array, with_q: bool = False) -> tuple[Array, Array, Array, Array | None]:
    """For twists (K, 6): ``R = exp(W)``, ``p = J_l(w) v``, ``V = J_l(w)`` and, if asked, Barfoot's ``Q``.

    ``Q(omega, v)`` is the lower-left block of the SE(3) left Jacobian (see
    :func:`iscr_fusion.lie.se3_left_jacobian`), with the Taylor branches of :mod:`iscr_fusion.lie`.
    """
    w, v = omega[:, :3], omega[:, 3:]
    theta = np.sqrt(np.einsum("ki,ki->k", w, w))
    a, b, c = _coefficients(theta)
    W = hat(w)
    W2 = W @ W
    I = np.eye(3)
    R = I + a[:, None, None] * W + b[:, None, None] * W2
    V = I + b[:, None, None] * W + c[:, None, None] * W2
    p = (V @ v[:, :, None])[:, :, 0]
    if not with_q:
        return R, p, V, None
    return R, p, V, q_from_hats(W, hat(v), theta)


def frames_on_grid(grid: MagnusGrid, c: Array, jacobian: bool = False) -> tuple[Array, Array | None]:
    """Frames ``T(s_j)`` (n_s, 4, 4) at the query points and, optionally, body Jacobians (n_s, 6, n_c)."""
    omega, d_omega = magnus_steps(grid, np.asarray(c, dtype=float), jacobian)
    R, p, V, Q = _exp_parts(omega, with_q=jacobian)
    K = grid.n_uniform
    T = np.zeros((K + 1, 4, 4))
    T[0] = np.eye(4)
    T[1:, :3, :3] = R[:K]
    T[1:, :3, 3] = p[:K]
    T[1:, 3, 3] = 1.0
    d = 1
    while d <= K:  # inclusive prefix products T_k = E_0 ... E_{k-1} (Hillis-Steele scan)
        T[d + 1:] = T[1:K + 1 - d] @ T[d + 1:]
        d *= 2
    edge, branch = grid.query_edge, grid.query_branch
    off = branch >= 0
    frames = T[edge].copy()
    if off.any():
        E = np.zeros((int(off.sum()), 4, 4))
        E[:, :3, :3] = R[branch[off]]
        E[:, :3, 3] = p[branch[off]]
        E[:, 3, 3] = 1.0
        frames[off] = frames[off] @ E
    if not jacobian:
        return frames, None
    # spatial contribution of step k: Ad(T_k) J_l(Omega_k) dOmega_k, with J_l = [[V, 0], [Q, V]]
    assert d_omega is not None and Q is not None
    dw, dv = d_omega[:, :3], d_omega[:, 3:]
    top = V @ dw
    bottom = Q @ dw + V @ dv
    start = np.concatenate([np.arange(K), edge[off]])  # start edge of every step
    sel = np.concatenate([np.arange(K), branch[off]])
    Rs, ps = T[start, :3, :3], T[start, :3, 3]
    s_top = Rs @ top[sel]
    s_bot = hat(ps) @ s_top + Rs @ bottom[sel]
    S = np.zeros((K + 1, 6, d_omega.shape[-1]))
    np.cumsum(s_top[:K], axis=0, out=S[1:, :3])
    np.cumsum(s_bot[:K], axis=0, out=S[1:, 3:])
    Sq = S[edge].copy()
    Sq[off, :3] += s_top[K:]
    Sq[off, 3:] += s_bot[K:]
    # body Jacobian: Ad(T_j^-1) S_j = [[R^T, 0], [-R^T hat(p), R^T]] S_j
    Rt = np.swapaxes(frames[:, :3, :3], -1, -2)
    J = np.empty_like(Sq)
    J[:, :3] = Rt @ Sq[:, :3]
    J[:, 3:] = Rt @ (Sq[:, 3:] - hat(frames[:, :3, 3]) @ Sq[:, :3])
    return frames, J


def stacked_tips(nodes_basis: Array, h: Array, C: Array, jacobian: bool = True) -> tuple[Array, Array | None]:
    """Tip frames (S, 4, 4) and body Jacobians (S, 6, n) of ``S`` segments in one vectorised pass.

    Order 4 only.  ``nodes_basis`` (S, K, 2, 3, n) is every segment's basis at its Gauss nodes
    (zero-padded to a common ``n``), ``h`` (S, K) the step lengths, ``C`` (S, n) the coefficients.
    Same maths as :func:`frames_on_grid` with the query at ``s = L``.
    """
    S, K = h.shape
    u = np.einsum("skgin,sn->skgi", nodes_basis, C)  # (S, K, 2, 3)
    u1, u2 = u[:, :, 0], u[:, :, 1]
    k = (np.sqrt(3.0) / 12.0) * h * h
    d = u1 - u2
    omega = np.empty((S * K, 6))
    om = omega.reshape(S, K, 6)
    om[..., :3] = (0.5 * h)[..., None] * (u1 + u2) + k[..., None] * cross(u1, u2)
    om[..., 3] = k * d[..., 1]
    om[..., 4] = -k * d[..., 0]
    om[..., 5] = h
    R, p, V, Q = _exp_parts(omega, with_q=jacobian)
    T = np.zeros((S, K + 1, 4, 4))
    T[:, 0] = np.eye(4)
    T[:, 1:, :3, :3] = R.reshape(S, K, 3, 3)
    T[:, 1:, :3, 3] = p.reshape(S, K, 3)
    T[:, 1:, 3, 3] = 1.0
    step = 1
    while step <= K:
        T[:, step + 1:] = T[:, 1:K + 1 - step] @ T[:, step + 1:]
        step *= 2
    tip = T[:, -1]
    if not jacobian:
        return tip, None
    B1, B2 = nodes_basis[:, :, 0], nodes_basis[:, :, 1]  # (S, K, 3, n)
    n = C.shape[1]
    dO = np.zeros((S, K, 6, n))
    dO[:, :, :3] = (0.5 * h)[..., None, None] * (B1 + B2) + k[..., None, None] * (
        hat(u1) @ B2 - hat(u2) @ B1)
    dB = B1 - B2
    dO[:, :, 3] = k[..., None] * dB[:, :, 1]
    dO[:, :, 4] = -k[..., None] * dB[:, :, 0]
    assert Q is not None
    dOf = dO.reshape(S * K, 6, n)
    top = V @ dOf[:, :3]
    bottom = Q @ dOf[:, :3] + V @ dOf[:, 3:]
    Rs = T[:, :-1, :3, :3].reshape(S * K, 3, 3)
    ps = T[:, :-1, :3, 3].reshape(S * K, 3)
    Rtop = Rs @ top
    s_top = Rtop.reshape(S, K, 3, n).sum(axis=1)
    s_bot = (hat(ps) @ Rtop + Rs @ bottom).reshape(S, K, 3, n).sum(axis=1)
    Rt = np.swapaxes(tip[:, :3, :3], -1, -2)
    J = np.empty((S, 6, n))
    J[:, :3] = Rt @ s_top
    J[:, 3:] = Rt @ (s_bot - hat(tip[:, :3, 3]) @ s_top)
    return tip, J
