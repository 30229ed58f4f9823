"""Static shape sensing (seed eq. 5): a per-sample Gauss–Newton solve of ``l(c) = l*``.

The maximum a posteriori shape minimises::

    f(x) = 1/2 |R^-1/2 (z - h(x))|^2 + 1/2 |S0^-1/2 (x - x0)|^2      (prior term optional)

by Gauss–Newton, ``(H^T R^-1 H + S0^-1) dx = H^T R^-1 (z - h) - S0^-1 (x - x0)``, with a
backtracking step-length safeguard and a Levenberg–Marquardt fallback when no step length
lowers ``f``.  The covariance is ``(H^T R^-1 H + S0^-1)^-1`` at the solution (without the prior
term when the readings alone make the state observable).  This is the baseline the
estimators must beat.  "Seed": A. L. Orekhov, J. Seo, N. Simaan, *Kinematics and Shape
Sensing of a Collaborative Continuum Robot*.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..errors import ObservabilityError
from ..kinematics.robot import Robot
from ..kinematics.segment import Segment
from .models import SensorSuite, StateLayout, as_reading

__all__ = ["ObservabilityError", "ShapeSolution", "solve_shape", "solve_shape_linear"]

MAX_ITERATIONS = 50
"""Gauss–Newton iterations of :func:`solve_shape`."""
STEP_TOL = 1e-11
"""Convergence: the largest state step [state units]."""
BACKTRACKING_STEPS = 8
"""Step halvings tried before the Levenberg–Marquardt fallback raises the damping."""
DAMPING_TRIALS = 30
"""Damping increases tried per iteration before giving up."""
MIN_DAMPING = 1e-6
"""Smallest nonzero Levenberg–Marquardt damping."""
RANK_RTOL = 1e-12
"""Singular values below this fraction of the largest mean an unobservable direction."""

_SOLO: weakref.WeakKeyDictionary[Segment, Robot] = weakref.WeakKeyDictionary()
_SUITES: weakref.WeakKeyDictionary[Robot, SensorSuite] = weakref.WeakKeyDictionary()


@dataclass
class ShapeSolution:
    """Result of :func:`solve_shape`: state ``mean``, ``cov``, and how the solve went.

    ``mean`` and ``cov`` are over the robot state ``q`` (``robot.state_size``; ``names`` its state
    names), ``cost`` is ``f`` at the solution and ``whitened_residual`` the noise-whitened reading
    residual ``R^-1/2 (z - h)``.  ``strain`` holds, per segment whose axial strain is estimated
    (``axial_strain_sigma``), its mean and std (-); they are solved for with ``q`` (the marginal
    ``cov`` of ``q`` includes their uncertainty).  ``state``, ``state_cov``, ``state_names``: the
    whole solved state ``[q, eps]`` (equal to ``mean``, ``cov``, ``names`` without strains).
    """

    mean: Array
    cov: Array
    iterations: int
    converged: bool
    cost: float
    names: list[str]
    whitened_residual: Array
    strain: dict[str, tuple[float, float]] = field(default_factory=dict)
    state: Array = field(default_factory=lambda: np.zeros(0))
    state_cov: Array = field(default_factory=lambda: np.zeros((0, 0)))
    state_names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.state.size:  # no strains: the state is q
            self.state, self.state_cov, self.state_names = self.mean, self.cov, list(self.names)


def _as_robot(target: Segment | Robot) -> Robot:
    """The robot itself, or a one-segment robot around a segment (cached here, per segment)."""
    if isinstance(target, Robot):
        return target
    robot = _SOLO.get(target)
    if robot is None:
        robot = _SOLO[target] = Robot(target.name, [target])
    return robot


def _suite(robot: Robot) -> SensorSuite:
    """The sensor suite of the robot's plain (random-walk, no bias) layout (cached here, per robot)."""
    suite = _SUITES.get(robot)
    if suite is None:
        suite = _SUITES[robot] = SensorSuite(StateLayout(robot))
    return suite


def readings_dict(target: Segment | Robot, readings: Mapping[str, float] | Array) -> dict[str, float]:
    """Readings as a name -> value dict; an array is taken in the description's string order."""
    if isinstance(readings, Mapping):
        return {str(k): as_reading(v) for k, v in readings.items()}
    names = _as_robot(target).string_names
    z = np.asarray(readings, dtype=float).ravel()
    if z.size != len(names):
        raise ValueError(f"expected {len(names)} string readings (description order), got {z.size}")
    return dict(zip(names, z.tolist()))


def solve_shape(target: Segment | Robot, readings: Mapping[str, float] | Array, prior: bool = True,
                x0: Array | None = None, max_iterations: int = MAX_ITERATIONS, tol: float = STEP_TOL) -> ShapeSolution:
    """Solve the static shape from one sample of readings (seed eq. 5).

    Parameters
    ----------
    target : a :class:`Segment` (state: its coefficients) or a whole :class:`Robot` (state:
        joints and coefficients; readings may then include tendons and encoders).
    readings : array in the description's string order, or dict name -> reading [m or rad].
    prior : include the Gaussian prior ``N(0, diag(prior_sigma^2))``.
    x0 : initial state (default: straight).
    max_iterations : Gauss–Newton iterations.  tol : step size [state units] for convergence.

    Raises
    ------
    ObservabilityError
        when ``prior=False`` and the readings leave part of the state unobservable.
    """
    robot = _as_robot(target)
    suite = _suite(robot)
    layout = suite.layout
    data = readings_dict(target, readings)  # non-finite readings are dropped by SensorSuite.split
    mu0, P0 = layout.prior()
    Lam = np.linalg.inv(P0) if prior else np.zeros_like(P0)
    x = np.zeros(layout.size)
    if x0 is not None:  # a robot state, or one with the strains too
        x0 = np.asarray(x0, dtype=float)
        x[: min(len(x0), layout.size)] = x0[: layout.size]

    def cost_of(xv: Array) -> tuple[float, Array, Array, Array, Array]:
        z, ev = suite.evaluate(xv, data)
        w = (z - ev.h) / ev.sigma
        d = xv - mu0
        return 0.5 * float(w @ w + d @ Lam @ d), z, ev.h, ev.H, ev.sigma

    f, z, h, H, sig = cost_of(x)
    lam = 0.0
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        Hw = H / sig[:, None]
        A = Hw.T @ Hw + Lam
        g = Hw.T @ ((z - h) / sig) - Lam @ (x - mu0)
        accepted = False
        for _ in range(DAMPING_TRIALS):
            M = A + lam * np.diag(np.diag(A) + 1e-12)
            dx = np.linalg.lstsq(M, g, rcond=None)[0]
            step = 1.0
            for _ in range(BACKTRACKING_STEPS):  # backtracking step-length safeguard
                xn = x + step * dx
                fn, zn, hn, Hn, sn = cost_of(xn)
                if fn <= f + 1e-4 * step * min(0.0, -float(g @ dx)) or fn <= f:
                    accepted = True
                    break
                step *= 0.5
            if accepted:
                break
            lam = max(MIN_DAMPING, 10.0 * lam)  # Levenberg–Marquardt fallback
        if not accepted:
            break
        small = float(np.max(np.abs(step * dx))) if dx.size else 0.0
        x, f, z, h, H, sig = xn, fn, zn, hn, Hn, sn
        lam = lam / 10.0 if lam > MIN_DAMPING else 0.0
        if small < tol:
            converged = True
            break
    Hw = H / sig[:, None]
    A = Hw.T @ Hw + Lam
    s = np.linalg.svd(A, compute_uv=False)
    if s.size and s[-1] <= s[0] * RANK_RTOL:
        raise ObservabilityError(
            "the readings leave part of the state unobservable; solve with prior=True "
            "(or run 'iscr-fusion analyze' to see which modes)")
    cov = np.linalg.inv(A)
    cov = 0.5 * (cov + cov.T)
    n = layout.n_q
    strain = {nm: (float(x[i]), float(np.sqrt(cov[i, i]))) for nm, i in layout.strain_index.items()}
    return ShapeSolution(x[:n], cov[:n, :n], it, converged, f, layout.names[:n], (z - h) / sig, strain,
                         x, cov, list(layout.names))


def is_linear(segment: Segment) -> bool:
    """True when the string readings are linear in ``c``: all parallel routing and no torsion mode.

    Then ``w = e3 + (u_x r_y - u_y r_x) e3`` and ``l = int (1 + u_x r_y - u_y r_x) ds``.
    """
    return segment.modes[2] == 0 and all(p.routing.kind == "parallel" for p in segment.strings.paths)


def solve_shape_linear(segment: Segment, readings: Array, prior: bool = True) -> ShapeSolution:
    """Closed form for planar parallel routing, where ``z = J c`` exactly (``J = dz/dc`` at 0).

    ``c = (J^T R^-1 J + S0^-1)^-1 J^T R^-1 z`` and ``cov = (J^T R^-1 J + S0^-1)^-1``.
    """
    if not is_linear(segment):
        raise ValueError("the closed form needs parallel strings and modes [n_x, n_y, 0]")
    z = np.asarray(readings, dtype=float)
    J = segment.strings.jacobian(np.zeros(segment.n_coeffs))
    Jw = J / segment.strings.sigmas[:, None]
    A = Jw.T @ Jw + (np.diag(1.0 / segment.prior_sigma**2) if prior else 0.0)
    cov = np.linalg.inv(A)
    c = cov @ (Jw.T @ (z / segment.strings.sigmas))
    return ShapeSolution(c, 0.5 * (cov + cov.T), 0, True, 0.0, list(segment.coefficient_names),
                         (z - J @ c) / segment.strings.sigmas)
