"""One tendon-actuated continuum segment: modal curvature, backbone, strings and tendons."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .basis import curvature_basis
from .magnus import MagnusGrid, frames_on_grid, make_grid
from .routing import PathSet, PathSpec

Array = NDArray[np.float64]


@dataclass
class Segment:
    """A continuum segment of length ``L`` with curvature ``u(s) = B(s) c``.

    Parameters
    ----------
    name : segment name.  length : ``L`` [m].  modes : ``(n_x, n_y, n_z)`` Chebyshev terms.
    origin : 4x4 transform from the previous element's end to the segment base.
    strings, tendons : path specifications (string potentiometers, actuation tendons).
    prior_sigma, process_sigma : per coefficient, (n_c,) [1/m] and [(1/m)/sqrt(s)].
    stiffness : ``{"EI": N m^2, "GJ": N m^2}`` (Cosserat simulator only).
    magnus_order : 4 or 6.  magnus_steps : uniform steps over ``[0, L]``.
    quadrature_order : Gauss–Legendre nodes per panel for path lengths.
    """

    name: str
    length: float
    modes: tuple[int, int, int]
    origin: Array = field(default_factory=lambda: np.eye(4))
    strings_spec: list[PathSpec] = field(default_factory=list)
    tendons_spec: list[PathSpec] = field(default_factory=list)
    prior_sigma: Array | None = None
    process_sigma: Array | None = None
    stiffness: dict[str, float] = field(default_factory=dict)
    magnus_order: int = 4
    magnus_steps: int = 16
    quadrature_order: int = 8

    def __post_init__(self) -> None:
        self.modes = tuple(int(m) for m in self.modes)  # type: ignore[assignment]
        self.n_coeffs = int(sum(self.modes))
        if self.prior_sigma is None:
            self.prior_sigma = np.full(self.n_coeffs, 10.0)
        if self.process_sigma is None:
            self.process_sigma = np.full(self.n_coeffs, 1.0)
        self.strings = PathSet(self.strings_spec, self.length, self.modes, self.quadrature_order)
        self.tendons = PathSet(self.tendons_spec, self.length, self.modes, self.quadrature_order)
        self._grids: dict[tuple, MagnusGrid] = {}
        self.solo_robot: Any = None  # a one-segment Robot for the static solve, built on first use
        self.coefficient_names = [f"{self.name}/c{ax}{k}" for ax, n in zip("xyz", self.modes) for k in range(n)]

    # ----------------------------------------------------------------- curvature
    def curvature(self, c: Array, s: Array) -> Array:
        """Curvature ``u(s) = B(s) c`` [1/m], shape (len(s), 3)."""
        return curvature_basis(s, self.length, self.modes) @ np.asarray(c, dtype=float)

    # ----------------------------------------------------------------- backbone
    def _grid(self, s: Array, steps: int | None, order: int | None) -> MagnusGrid:
        s = np.atleast_1d(np.asarray(s, dtype=float))
        key = (s.tobytes(), steps or self.magnus_steps, order or self.magnus_order)
        grid = self._grids.get(key)
        if grid is None:
            if len(self._grids) > 64:
                self._grids.clear()
            grid = make_grid(self.length, self.modes, s, key[1], key[2])
            self._grids[key] = grid
        return grid

    def frames(self, c: Array, s: Array, steps: int | None = None, order: int | None = None) -> Array:
        """Backbone frames ``T(s)`` (len(s), 4, 4) in the segment base frame.

        ``steps`` uniform Magnus steps (refined at every query point) of ``order`` 4 or 6.
        """
        return frames_on_grid(self._grid(s, steps, order), c)[0]

    def frames_and_jacobians(self, c: Array, s: Array, steps: int | None = None,
                             order: int | None = None) -> tuple[Array, Array]:
        """Frames (len(s), 4, 4) and body-twist Jacobians ``dT/dc`` (len(s), 6, n_c).

        ``T(s; c + dc) = T(s; c) exp(hat(J(s) dc))`` with twists ``[omega; v]``.
        """
        frames, J = frames_on_grid(self._grid(s, steps, order), c, jacobian=True)
        assert J is not None
        return frames, J

    def tip(self, c: Array) -> Array:
        """Frame at ``s = L`` (4x4), segment base frame."""
        return self.frames(c, [self.length])[0]

    # ----------------------------------------------------------------- strings and tendons
    def string_lengths(self, c: Array) -> Array:
        """Absolute string path lengths (seed eq. 4) [m]."""
        return self.strings.lengths(c)

    def string_readings(self, c: Array) -> Array:
        """String readings ``l(c) - l(0)`` [m]."""
        return self.strings.readings(c)

    def string_jacobian(self, c: Array) -> Array:
        """``d(readings)/dc`` (n_strings, n_c) (seed eq. 6)."""
        return self.strings.jacobian(c)

    def tendon_lengths(self, c: Array) -> Array:
        """Absolute tendon path lengths [m]."""
        return self.tendons.lengths(c)

    def tendon_readings(self, c: Array) -> Array:
        """Tendon readings ``l(c) - l(0)`` [m]."""
        return self.tendons.readings(c)

    def tendon_jacobian(self, c: Array) -> Array:
        """``d(tendon readings)/dc`` (n_tendons, n_c)."""
        return self.tendons.jacobian(c)
