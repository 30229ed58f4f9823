"""Routing paths of strings and tendons, and their lengths by Gauss–Legendre quadrature.

A path is ``p_i(s) = p(s) + R(s) r_i(s)`` with ``r_i = [r_x, r_y, 0]`` in the backbone frame
(``datasets/README.md`` section 1).  Its length is local in ``s`` (seed eq. 4)::

    l_i(c) = int_0^{end_i} |w_i(s)| ds,   w_i = e3 + u(s) x r_i(s) + r_i'(s)

and since ``u(s) = B(s) c`` the integrand vector is affine in ``c``:
``w_i(s) = e3 + r_i'(s) - hat(r_i(s)) B(s) c``.  The Jacobian (seed eq. 6) is::

    dl_i/dc = int_0^{end_i} (w_i / |w_i|)^T (-hat(r_i) B(s)) ds

Everything that does not depend on ``c`` is precomputed at the quadrature nodes, so one
evaluation of all readings and their Jacobian is a handful of vectorised numpy calls.

"Seed": A. L. Orekhov, J. Seo, N. Simaan, *Kinematics and Shape Sensing of a Collaborative
Continuum Robot* (the equations numbered there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from .._typing import Array, IntArray
from .basis import curvature_basis
from .lie import hat

ROUTING_KINDS = ("parallel", "helical", "table")


@dataclass(frozen=True)
class Routing:
    """Offset ``r(s) = [r_x(s), r_y(s), 0]`` of a path from the backbone [m].

    Attributes
    ----------
    kind : ``parallel`` (constant radius and phase), ``helical`` (phase
        ``phase + 2 pi turns s / L``) or ``table`` (cubic spline through ``table_s``).
    radius : m.  phase : rad, from ``x`` towards ``y``.  turns : revolutions over [0, L].
    segment_length : ``L`` [m], needed by ``helical``.
    """

    kind: str
    radius: float = 0.0
    phase: float = 0.0
    turns: float = 0.0
    segment_length: float = 1.0
    table_s: tuple[float, ...] = ()
    table_rx: tuple[float, ...] = ()
    table_ry: tuple[float, ...] = ()
    _splines: tuple[Any, ...] = field(default=(), compare=False, repr=False)  # scipy CubicSplines (table)

    def __post_init__(self) -> None:
        if self.kind not in ROUTING_KINDS:
            raise ValueError(f"unknown routing {self.kind!r} (expected one of {', '.join(ROUTING_KINDS)})")
        if self.kind == "table":
            from scipy.interpolate import CubicSpline  # only tabulated routing needs scipy
            s = np.asarray(self.table_s, dtype=float)
            object.__setattr__(self, "_splines", (CubicSpline(s, np.asarray(self.table_rx)),
                                                  CubicSpline(s, np.asarray(self.table_ry))))

    def offsets(self, s: Array) -> tuple[Array, Array]:
        """``r(s)`` and ``r'(s) = dr/ds``, each of shape (len(s), 3) [m, m/m]."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        r = np.zeros((s.size, 3))
        dr = np.zeros((s.size, 3))
        if self.kind == "table":
            sx, sy = self._splines
            r[:, 0], r[:, 1] = sx(s), sy(s)
            dr[:, 0], dr[:, 1] = sx(s, 1), sy(s, 1)
            return r, dr
        rate = 2.0 * np.pi * self.turns / self.segment_length if self.kind == "helical" else 0.0
        phi = self.phase + rate * s
        r[:, 0] = self.radius * np.cos(phi)
        r[:, 1] = self.radius * np.sin(phi)
        dr[:, 0] = -self.radius * rate * np.sin(phi)
        dr[:, 1] = self.radius * rate * np.cos(phi)
        return r, dr

    def breakpoints(self, end: float) -> Array:
        """Panel edges on [0, end] for composite quadrature (spline knots for ``table``)."""
        if self.kind == "table":
            knots = np.asarray(self.table_s, dtype=float)
            inner = knots[(knots > 0.0) & (knots < end)]
            return np.unique(np.concatenate([[0.0, end], inner]))
        panels = max(2, int(np.ceil(4 * abs(self.turns) * end / self.segment_length)) + 1) \
            if self.kind == "helical" else 2
        return np.linspace(0.0, end, panels + 1)


@lru_cache(maxsize=16)
def _leggauss(order: int) -> tuple[Array, Array]:
    """Gauss–Legendre nodes and weights on [-1, 1] (computed once per order; not to be modified)."""
    x, w = np.polynomial.legendre.leggauss(order)
    return x, w


def gauss_legendre(edges: Array, order: int) -> tuple[Array, Array]:
    """Composite Gauss–Legendre nodes and weights on the panels ``edges`` (``order`` per panel)."""
    x, w = _leggauss(order)
    a, b = edges[:-1, None], edges[1:, None]
    nodes = 0.5 * (b - a) * x[None, :] + 0.5 * (a + b)
    weights = 0.5 * (b - a) * w[None, :]
    return nodes.ravel(), weights.ravel()


@dataclass(frozen=True)
class PathSpec:
    """One string or tendon: its name, routing, end [m], reading noise ``sigma`` [m], bias rate."""

    name: str
    routing: Routing
    end: float
    sigma: float
    bias_sigma: float | None = None


def path_readings(W0: Array, G: Array, weights: Array, starts: IntArray, lengths0: Array,
                  c: Array) -> tuple[Array, Array]:
    """Readings ``z = l(c) - l(0)`` (..., m) and ``dz/dc`` (..., m, n) of paths whose length integrand
    at the quadrature nodes is affine in ``c`` (seed eqs. 4 and 6)::

        w_q = W0_q + G_q c,   l = sum_q weights_q |w_q|,   dl/dc = sum_q weights_q (w_q / |w_q|)^T G_q

    The nodes of every path follow one another (no padding): ``W0`` (N, 3), ``G`` (N, 3, n),
    ``weights`` (N,); path ``p`` has the nodes ``starts[p]:starts[p + 1]``; ``c`` is (n,) or a
    batch (..., n).  The one implementation of the reading model (compiled,
    :mod:`iscr_fusion.kinematics._compiled`): a segment's :class:`PathSet` calls it with its
    coefficients, the EKF with every path of a message stacked over the state (``G`` in state
    columns).
    """
    from ._compiled import readings
    c = np.asarray(c, dtype=float)
    lead, n = c.shape[:-1], c.shape[-1]
    z, J = readings(W0, G, weights, starts, lengths0, c.reshape(-1, n))
    assert J is not None
    return z.reshape(lead + z.shape[1:]), J.reshape(lead + J.shape[1:])


class PathSet:
    """The routing paths of one kind (strings or tendons) of one segment, ready to evaluate.

    Precomputes, at the composite Gauss–Legendre nodes of every path (one after another), the
    affine map ``w = W0 + G c`` of the length integrand and the weights.

    Parameters
    ----------
    paths : the path specifications, in description order.
    length : segment length [m].  modes : ``(n_x, n_y, n_z)``.
    order : Gauss–Legendre nodes per panel.
    """

    def __init__(self, paths: list[PathSpec], length: float, modes: tuple[int, int, int],
                 order: int = 8) -> None:
        self.paths = list(paths)
        self.names = [p.name for p in self.paths]
        self.sigmas = np.array([p.sigma for p in self.paths], dtype=float)
        self.n_coeffs = int(sum(modes))
        nodes, weights = [], []
        for p in self.paths:
            s, w = gauss_legendre(p.routing.breakpoints(p.end), order)
            nodes.append(s)
            weights.append(w)
        m = len(self.paths)
        counts = [len(q) for q in nodes]
        N = sum(counts)
        # the nodes of every path one after another; S sums each path's nodes
        self._weights = np.concatenate(weights) if m else np.zeros(0)
        self._W0 = np.zeros((N, 3))
        self._G = np.zeros((N, 3, self.n_coeffs))
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        for p, q, k in zip(self.paths, nodes, self._starts):
            r, dr = p.routing.offsets(q)
            sl = slice(int(k), int(k) + len(q))
            self._W0[sl] = dr + np.array([0.0, 0.0, 1.0])
            self._G[sl] = -hat(r) @ curvature_basis(q, length, modes)
        self._lengths0: Array | None = None

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def lengths0(self) -> Array:
        """Path lengths of the straight segment ``l(0)`` [m] (computed on first use)."""
        if self._lengths0 is None:
            self._lengths0 = self.lengths(np.zeros(self.n_coeffs))
        return self._lengths0

    def index(self, names: list[str]) -> Array:
        """Indices of ``names`` in this set (``KeyError`` for an unknown name)."""
        lookup = {n: i for i, n in enumerate(self.names)}
        return np.array([lookup[n] for n in names], dtype=int)

    def lengths(self, c: Array) -> Array:
        """Absolute path lengths ``l(c)`` [m], shape (m,) (or (..., m) for coefficients (..., n_c))."""
        from ._compiled import readings
        c = np.asarray(c, dtype=float)
        z, _ = readings(self._W0, self._G, self._weights, self._starts, np.zeros(len(self.paths)),
                        c.reshape(-1, self.n_coeffs), jacobian=False)
        out: Array = z.reshape(c.shape[:-1] + z.shape[1:])
        return out

    def readings(self, c: Array) -> Array:
        """Readings ``z = l(c) - l(0)`` [m], shape (m,) (or (..., m))."""
        return self.lengths(c) - self.lengths0

    def readings_and_jacobian(self, c: Array) -> tuple[Array, Array]:
        """Readings (m,) [m] and their Jacobian ``dz/dc`` (m, n_c) [m per 1/m] in one pass; for a
        batch of coefficients (..., n_c): (..., m) and (..., m, n_c), in the same numpy calls."""
        return path_readings(self._W0, self._G, self._weights, self._starts, self.lengths0, np.asarray(c, dtype=float))

    def quadrature(self, i: int) -> tuple[Array, Array, Array]:
        """Path ``i`` at its quadrature nodes, as :func:`path_readings` takes it: ``W0`` (q, 3),
        ``G`` (q, 3, n_c) of its integrand ``w = W0 + G c`` and its weights (q,)."""
        sl = slice(int(self._starts[i]), int(self._starts[i + 1]))
        return self._W0[sl], self._G[sl], self._weights[sl]

    def jacobian(self, c: Array) -> Array:
        """Reading Jacobian ``dz/dc`` (m, n_c)."""
        return self.readings_and_jacobian(c)[1]
