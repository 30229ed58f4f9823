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

Batches and the compiled kernel
-------------------------------
Every function takes coefficients ``c`` of shape (n_c,) or a batch (..., n_c) (e.g. every state
of a recording) and returns arrays with the same leading axes.  The exponentials, their
products and the Jacobian accumulation run in one compiled (numba) kernel,
:mod:`iscr_fusion.kinematics._compiled`, which also forms the 4th-order steps; the 6th-order
steps are formed here in numpy and passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._typing import Array, IntArray
from .basis import curvature_basis
from .lie import cross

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
    """Reversed bracket of (value, derivative) pairs; values (..., K, 6), derivatives (..., K, n_c, 6)."""
    val = reversed_bracket(x[0], y[0])
    if x[1] is None or y[1] is None:
        return val, None
    der = reversed_bracket(x[1], y[0][..., None, :]) + reversed_bracket(x[0][..., None, :], y[1])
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
    indexes it); on an edge, ``query_branch[j] = -1``.  ``step_start`` is the edge where each
    step starts; ``basis_rows`` the basis at every Gauss node as one (K + M) * n_gauss * 3 by n_c matrix.
    """

    steps: Array  # (K + M,) step lengths: K uniform steps then M partial steps
    nodes_basis: Array  # (K + M, n_gauss, 3, n_c)
    n_uniform: int
    query_edge: IntArray  # (n_s,) start edge of each query
    query_branch: IntArray  # (n_s,) index into steps of the partial step, or -1
    order: int
    step_start: IntArray  # (K + M,) start edge of every step
    basis_rows: Array  # (K + M) * n_gauss * 3, n_c)


def make_grid(length: float, modes: tuple[int, int, int], s: Array, steps: int, order: int) -> MagnusGrid:
    """Build the step grid for query points ``s`` [m]: ``steps`` uniform steps of Magnus ``order``."""
    if order not in _GAUSS:
        raise ValueError(f"Magnus order must be 4 or 6, not {order}")
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, length)
    h0 = length / steps
    pos = s / h0
    edge = np.clip(np.floor(pos + 1e-9).astype(np.int64), 0, steps)
    on_edge = np.abs(pos - np.round(pos)) < 1e-9
    edge = np.where(on_edge, np.round(pos).astype(np.int64), edge)
    starts = list(np.arange(steps) * h0)
    lengths = [h0] * steps
    start_edge = list(range(steps))
    branch = np.full(s.size, -1, dtype=np.int64)
    for j in np.flatnonzero(~on_edge):
        branch[j] = len(lengths)
        starts.append(edge[j] * h0)
        lengths.append(s[j] - edge[j] * h0)
        start_edge.append(int(edge[j]))
    starts_a, h = np.asarray(starts), np.asarray(lengths)
    tau = _GAUSS[order]
    nodes = starts_a[:, None] + h[:, None] * tau[None, :]
    B = curvature_basis(nodes.ravel(), length, modes).reshape(len(h), len(tau), 3, -1)
    return MagnusGrid(h, B, steps, edge.astype(np.int64), branch, order, np.asarray(start_edge, dtype=np.int64),
                      np.ascontiguousarray(B.reshape(-1, B.shape[-1])))


def magnus_steps(grid: MagnusGrid, c: Array, jacobian: bool) -> tuple[Array, Array | None]:
    """``Omega_k`` (..., K, 6) and, if asked, ``dOmega_k/dc`` (..., K, 6, n_c) for coefficients ``c`` (..., n_c).

    Order 4: ``omega = h/2 (u1 + u2) + k u1 x u2``, ``v = h e3 + k (u1 - u2) x e3`` with
    ``k = sqrt(3)/12 h^2`` (the compiled kernel forms them); order 6: the brackets above, in numpy.
    """
    c = np.asarray(c, dtype=float)
    B = grid.nodes_basis
    h = grid.steps
    if grid.order == 4:
        from ._compiled import steps_order4
        lead, n_c = c.shape[:-1], c.shape[-1]
        omega, dO = steps_order4(B, h, c.reshape(-1, n_c), jacobian)
        return omega.reshape(lead + omega.shape[1:]), (None if dO is None else dO.reshape(lead + dO.shape[1:]))
    K, n_g = B.shape[:2]
    u = (grid.basis_rows @ c[..., None])[..., 0].reshape(c.shape[:-1] + (K, n_g, 3))
    A = np.concatenate([u, np.broadcast_to([0.0, 0.0, 1.0], u.shape)], axis=-1)  # (..., K, n_g, 6)
    dA = None
    if jacobian:
        dA = np.zeros((K, n_g, B.shape[-1], 6))
        dA[..., :3] = np.swapaxes(B, -1, -2)
    A1, A2, A3 = [(A[..., i, :], dA[:, i] if dA is not None else None) for i in range(n_g)]
    al1 = _lin((h, A2))
    al2 = _lin((np.sqrt(15.0) * h / 3.0, A3), (-np.sqrt(15.0) * h / 3.0, A1))
    al3 = _lin((10.0 * h / 3.0, A3), (-20.0 * h / 3.0, A2), (10.0 * h / 3.0, A1))
    C1 = _br(al1, al2)
    C2 = _lin((-1.0 / 60.0, _br(al1, _lin((2.0, al3), (1.0, C1)))))
    omega, d_omega = _lin((1.0, al1), (1.0 / 12.0, al3),
                          (1.0 / 240.0, _br(_lin((-20.0, al1), (-1.0, al3), (1.0, C1)), _lin((1.0, al2), (1.0, C2)))))
    if d_omega is None:
        return omega, None
    d_omega = np.broadcast_to(d_omega, omega.shape[:-1] + d_omega.shape[-2:])
    return omega, np.swapaxes(d_omega, -1, -2)


def frames_on_grid(grid: MagnusGrid, c: Array, jacobian: bool = False) -> tuple[Array, Array | None]:
    """Frames ``T(s_j)`` (..., n_s, 4, 4) at the query points and, optionally, body Jacobians
    (..., n_s, 6, n_c), for coefficients ``c`` of shape (n_c,) or (..., n_c) (a batch of shapes)."""
    from . import _compiled
    c = np.asarray(c, dtype=float)
    lead, n_c = c.shape[:-1], c.shape[-1]
    if grid.order == 4:
        frames, J = _compiled.frames_order4(grid.nodes_basis, grid.steps, c.reshape(-1, n_c), grid.step_start,
                                            grid.n_uniform, grid.query_edge, grid.query_branch, jacobian)
    else:
        omega, d_omega = magnus_steps(grid, c, jacobian)
        n_steps = len(grid.steps)
        frames, J = _compiled.frames_from_steps(
            omega.reshape(-1, n_steps, 6), None if d_omega is None else d_omega.reshape(-1, n_steps, 6, n_c),
            grid.step_start, grid.n_uniform, grid.query_edge, grid.query_branch)
    n_s = len(grid.query_edge)
    return frames.reshape(lead + (n_s, 4, 4)), (None if J is None else J.reshape(lead + (n_s, 6, n_c)))


def stacked_tips(nodes_basis: Array, h: Array, C: Array, jacobian: bool = True) -> tuple[Array, Array | None]:
    """Tip frames (..., S, 4, 4) and body Jacobians (..., S, 6, n) of ``S`` segments in one pass.

    Order 4 only.  ``nodes_basis`` (S, K, 2, 3, n) is every segment's basis at its Gauss nodes
    (zero-padded to a common ``n``), ``h`` (S, K) the step lengths, ``C`` (..., S, n) the
    coefficients.  Same maths as :func:`frames_on_grid` with the query at ``s = L``.
    """
    from ._compiled import tips_order4
    C = np.asarray(C, dtype=float)
    S, n = C.shape[-2:]
    lead = C.shape[:-2]
    tips, J = tips_order4(nodes_basis, h, C.reshape(-1, S, n), jacobian)
    return tips.reshape(lead + (S, 4, 4)), (None if J is None else J.reshape(lead + (S, 6, n)))
