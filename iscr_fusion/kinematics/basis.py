"""Modal curvature basis: Chebyshev polynomials on a segment (``datasets/README.md`` section 1).

``u(s) = [phi_x(s) . c_x, phi_y(s) . c_y, phi_z(s) . c_z]`` with ``phi(s)`` holding
``T_0 .. T_{n-1}`` at ``x = 2 s / L - 1``.  As a matrix, ``u(s) = B(s) c`` with the
block-diagonal ``B(s)`` of shape (3, n_c), ``n_c = n_x + n_y + n_z``.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev as _cheb

from .._typing import Array


def chebyshev(s: Array, length: float, n: int, derivative: int = 0) -> Array:
    """``T_k(2 s / L - 1)`` (or its ``derivative``-th derivative w.r.t. ``s``), shape (len(s), n).

    Parameters
    ----------
    s : array of arc lengths [m], any values (extrapolation is the polynomial itself).
    length : segment length ``L`` [m].
    n : number of terms ``T_0 .. T_{n-1}``; 0 gives an empty (len(s), 0) array.
    derivative : order of the derivative in ``s``; each order multiplies by ``2 / L``.
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    if n == 0:
        return np.zeros((s.size, 0))
    x = 2.0 * s / length - 1.0
    if derivative == 0:
        return np.asarray(_cheb.chebvander(x, n - 1), dtype=float)
    out = np.empty((s.size, n))
    scale = (2.0 / length) ** derivative
    for k in range(n):
        coef = np.zeros(n)
        coef[k] = 1.0
        out[:, k] = _cheb.chebval(x, _cheb.chebder(coef, derivative)) * scale if k >= derivative else 0.0
    return out


def curvature_basis(s: Array, length: float, modes: tuple[int, int, int]) -> Array:
    """Block-diagonal ``B(s)`` of shape (len(s), 3, n_c) such that ``u(s) = B(s) @ c`` [1/m]."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    n_c = int(sum(modes))
    B = np.zeros((s.size, 3, n_c))
    col = 0
    for axis, n in enumerate(modes):
        B[:, axis, col:col + n] = chebyshev(s, length, n)
        col += n
    return B


def constant_curvature_coefficients(modes: tuple[int, int, int], kappa: Array) -> Array:
    """Coefficients ``c`` giving the constant curvature ``u = kappa`` (uses ``T_0 = 1``).

    Raises ``ValueError`` if a nonzero component has no mode.
    """
    kappa = np.asarray(kappa, dtype=float)
    c = np.zeros(int(sum(modes)))
    col = 0
    for axis, n in enumerate(modes):
        if n:
            c[col] = kappa[axis]
        elif kappa[axis] != 0.0:
            raise ValueError(f"component {'xyz'[axis]} has no modes")
        col += n
    return c
