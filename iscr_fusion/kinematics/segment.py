"""One tendon-actuated continuum segment: modal curvature, backbone, strings and tendons.

Curvature ``u(s) = B(s) c`` (seed eq. 1), backbone ``T'(s) = T(s) hat([u(s); e3])`` by the
Magnus expansion (seed eq. 2), string and tendon paths ``p + R r`` (seed eq. 3) with their
lengths (seed eq. 4) and Jacobians (seed eq. 6).  "Seed" is the paper this project builds
on: A. L. Orekhov, J. Seo, N. Simaan, *Kinematics and Shape Sensing of a Collaborative
Continuum Robot*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from .basis import curvature_basis
from .description import (
    DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA,
    DEFAULT_MAGNUS_ORDER,
    DEFAULT_MAGNUS_STEPS,
    DEFAULT_PRIOR_SIGMA,
    DEFAULT_PROCESS_SIGMA,
    DEFAULT_QUADRATURE_ORDER,
)
from .magnus import MagnusGrid, frames_on_grid, make_grid
from .routing import PathSet, PathSpec

GRID_CACHE_SIZE = 64
"""Magnus step grids kept per segment (one per distinct set of query points)."""


def per_coefficient(values: tuple[float, float, float] | list[float] | Array,
                    modes: tuple[int, int, int]) -> Array:
    """One value per coefficient from one value per curvature component ``u_x, u_y, u_z``."""
    return np.concatenate([np.full(n, float(v)) for v, n in zip(values, modes)])


@dataclass(eq=False)
class Segment:
    """A continuum segment of length ``L`` with curvature ``u(s) = B(s) c``.

    Parameters
    ----------
    name : segment name.  length : ``L`` [m].  modes : ``(n_x, n_y, n_z)`` Chebyshev terms.
    origin : 4x4 transform from the previous element's end to the segment base.
    strings_spec, tendons_spec : path specifications (string potentiometers, actuation tendons).
    prior_sigma, process_sigma : per coefficient, (n_c,) [1/m] and [(1/m)/sqrt(s)]; when left
        out (empty), the description's defaults (:data:`~iscr_fusion.kinematics.description.DEFAULT_PRIOR_SIGMA`,
        :data:`~iscr_fusion.kinematics.description.DEFAULT_PROCESS_SIGMA`).
    stiffness : ``{"EI": N m^2, "GJ": N m^2, "EA": N, "GA": N}`` (Cosserat simulator only).
    rod : ``{"density": kg/m^3, "area": m^2}`` of the backbone rod (the URDF's ``<inertial>`` only).
    axial_strain_sigma : prior std of the segment's mean axial strain ``eps`` (-); when given, the
        estimators carry ``eps`` as a state (:mod:`iscr_fusion.estimation.models`).
    axial_strain_process_sigma : its random-walk rate [1/sqrt(s)].
    magnus_order : 4 or 6.  magnus_steps : uniform steps over ``[0, L]``.
    quadrature_order : Gauss–Legendre nodes per panel for path lengths.
    """

    name: str
    length: float
    modes: tuple[int, int, int]
    origin: Array = field(default_factory=lambda: np.eye(4))
    strings_spec: list[PathSpec] = field(default_factory=list)
    tendons_spec: list[PathSpec] = field(default_factory=list)
    prior_sigma: Array = field(default_factory=lambda: np.zeros(0))
    process_sigma: Array = field(default_factory=lambda: np.zeros(0))
    stiffness: dict[str, float] = field(default_factory=dict)
    magnus_order: int = DEFAULT_MAGNUS_ORDER
    magnus_steps: int = DEFAULT_MAGNUS_STEPS
    quadrature_order: int = DEFAULT_QUADRATURE_ORDER
    axial_strain_sigma: float | None = None
    axial_strain_process_sigma: float = DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA
    rod: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = tuple(int(k) for k in self.modes)
        self.modes = (m[0], m[1], m[2])
        self.n_coeffs = int(sum(self.modes))
        given = {"prior_sigma": (self.prior_sigma, DEFAULT_PRIOR_SIGMA),
                 "process_sigma": (self.process_sigma, DEFAULT_PROCESS_SIGMA)}
        for key, (value, default) in given.items():  # empty (or None): the description's default
            v = per_coefficient(default, self.modes) if value is None or np.size(value) == 0 else \
                np.asarray(value, dtype=float)
            if v.shape != (self.n_coeffs,):
                raise ValueError(f"{key} needs one value per coefficient ({self.n_coeffs}), got shape {v.shape}")
            setattr(self, key, v)
        self.strings = PathSet(self.strings_spec, self.length, self.modes, self.quadrature_order)
        self.tendons = PathSet(self.tendons_spec, self.length, self.modes, self.quadrature_order)
        self._grids: dict[tuple[bytes, int, int], MagnusGrid] = {}
        self.coefficient_names = [f"{self.name}/c{ax}{k}" for ax, n in zip("xyz", self.modes) for k in range(n)]

    # ----------------------------------------------------------------- curvature
    def curvature(self, c: Array, s: Array) -> Array:
        """Curvature ``u(s) = B(s) c`` [1/m], shape (len(s), 3)."""
        out: Array = curvature_basis(s, self.length, self.modes) @ np.asarray(c, dtype=float)
        return out

    # ----------------------------------------------------------------- backbone
    def grid(self, s: Array | list[float], steps: int | None = None, order: int | None = None) -> MagnusGrid:
        """The Magnus step grid for query points ``s`` (cached per distinct ``s``)."""
        sa = np.atleast_1d(np.asarray(s, dtype=float))
        key = (sa.tobytes(), steps or self.magnus_steps, order or self.magnus_order)
        grid = self._grids.get(key)
        if grid is None:
            if len(self._grids) > GRID_CACHE_SIZE:
                self._grids.clear()
            grid = make_grid(self.length, self.modes, sa, key[1], key[2])
            self._grids[key] = grid
        return grid

    def frames(self, c: Array, s: Array | list[float], steps: int | None = None,
               order: int | None = None) -> Array:
        """Backbone frames ``T(s)`` (len(s), 4, 4) in the segment base frame.

        ``steps`` uniform Magnus steps (refined at every query point) of ``order`` 4 or 6.
        """
        return frames_on_grid(self.grid(s, steps, order), c)[0]

    def frames_and_jacobians(self, c: Array, s: Array | list[float], steps: int | None = None,
                             order: int | None = None) -> tuple[Array, Array]:
        """Frames (len(s), 4, 4) and body-twist Jacobians ``dT/dc`` (len(s), 6, n_c).

        ``T(s; c + dc) = T(s; c) exp(hat(J(s) dc))`` with twists ``[omega; v]``.
        """
        frames, J = frames_on_grid(self.grid(s, steps, order), c, jacobian=True)
        assert J is not None
        return frames, J

    def tip(self, c: Array) -> Array:
        """Frame at ``s = L`` (4x4), segment base frame."""
        out: Array = self.frames(c, [self.length])[0]
        return out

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
