"""Static shape sensing (seed eq. 5): a per-sample Gauss–Newton solve of ``l(c) = l*``.

The maximum a posteriori shape minimises::

    f(x) = 1/2 |R^-1/2 (z - h(x))|^2 + 1/2 |S0^-1/2 (x - x0)|^2      (prior term optional)

by Gauss–Newton, ``(H^T R^-1 H + S0^-1) dx = H^T R^-1 (z - h) - S0^-1 (x - x0)``, with a
backtracking step-length safeguard and a Levenberg–Marquardt fallback when no step length
lowers ``f`` (``f`` must not rise: the step is halved up to :data:`BACKTRACKING_STEPS` times, then
the damping ``lam`` of ``A + lam diag(A)`` raised tenfold, up to :data:`DAMPING_TRIALS` times).  It
has converged when a step moves no state by more than :data:`STEP_TOL`, or when the step's
predicted decrease ``g^T dx / 2`` is below the resolution of ``f`` (:data:`COST_RESOLUTION`): in
a direction the readings barely see, ``f`` is flat to rounding while the step is still ~1e-8, and
the search could only wander along it (the solution there is determined to ~1e-7 in any case:
starting elsewhere moves it by that much).  The samples of a recording are independent: they are
solved in batches (:func:`solve_shapes`), every step for all of them at once.  The covariance is
``(H^T R^-1 H + S0^-1)^-1`` at the solution (without the prior term when the readings alone make
the state observable).  This is the baseline the estimators must beat.  "Seed": A. L. Orekhov,
J. Seo, N. Simaan, *Kinematics and Shape Sensing of a Collaborative Continuum Robot*.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array, IntArray
from ..errors import ObservabilityError
from ..kinematics._compiled import readings
from ..kinematics.robot import Robot
from ..kinematics.segment import Segment
from .models import EncoderModel, SensorSuite, StateLayout, as_reading

__all__ = ["ObservabilityError", "ShapeSolution", "solve_shape", "solve_shape_linear", "solve_shapes"]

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
COST_RESOLUTION = 64.0 * float(np.finfo(float).eps)
"""A Gauss–Newton step whose predicted decrease ``g^T dx / 2`` is at most this fraction of ``f``
cannot be told from rounding: the solve has converged (as far as ``f`` can say)."""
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
    data = readings_dict(target, readings)  # non-finite readings are dropped by SensorSuite.split
    return solve_shapes(robot, [data], prior, None if x0 is None else np.asarray(x0, dtype=float)[None],
                        max_iterations, tol)[0]


BATCH = 512
"""Samples solved together by :func:`solve_shapes` (bounds the stacked Jacobians' memory)."""
STRIDE = 8
"""``solve_shapes(warm=True)``: one sample in this many is solved from the straight shape first."""


class _Batch:
    """Samples stacked over every sensor of the suite: readings ``z`` (B, M) and whitening weights
    ``wt`` (B, M), ``1 / sigma`` where the sample has a usable reading and 0 where it has none (a
    row of zeros adds nothing to the normal equations: the same solve as the sample's own rows)."""

    def __init__(self, suite: SensorSuite, z: Array, wt: Array) -> None:
        self.models = suite.models
        self.z = z
        self.wt = wt
        self.n = suite.layout.size

    def evaluate(self, X: Array) -> tuple[Array, Array]:
        """``h`` (B, M) and ``H`` (B, M, n) of every sensor at the states ``X`` (B, n), each model
        evaluated for all the states in one call."""
        if not self.models:
            return np.zeros((len(X), 0)), np.zeros((len(X), 0, self.n))
        hs, Hs = zip(*(m.evaluate_all(X) for m in self.models))
        return (np.concatenate(hs, axis=1), np.concatenate(Hs, axis=1)) if len(hs) > 1 else (hs[0], Hs[0])

    def values(self, X: Array) -> Array:
        """``h`` (B, M) alone (the same numbers as :meth:`evaluate`'s, without the Jacobian: a trial
        point of the step-length search needs only its cost)."""
        out = []
        for m in self.models:
            if isinstance(m, EncoderModel):
                out.append(X[:, m.cols])
                continue
            p = m.paths
            z = readings(p._W0, p._G, p._weights, p._starts, p.lengths0, X[:, m.cols], jacobian=False)[0]
            rows = m._bias_rows
            if len(rows):
                z[:, rows] += X[:, m.bias_cols[rows]]
            if m.strain_col >= 0:
                z += X[:, m.strain_col, None] * p.lengths0
            out.append(z)
        return np.concatenate(out, axis=1) if len(out) > 1 else out[0] if out else np.zeros((len(X), 0))


def _solve(M: Array, g: Array) -> Array:
    """``M^-1 g`` of a stack of systems (B, n, n), (B, n); least squares for a singular one."""
    try:
        out = np.asarray(np.linalg.solve(M, g[..., None])[..., 0], dtype=float)
        if np.all(np.isfinite(out)):
            return out
    except np.linalg.LinAlgError:
        pass
    return np.stack([np.linalg.lstsq(Mk, gk, rcond=None)[0] for Mk, gk in zip(M, g)])


def solve_shapes(robot: Robot, samples: Sequence[Mapping[str, float]], prior: bool = True,
                 x0: Array | None = None, max_iterations: int = MAX_ITERATIONS, tol: float = STEP_TOL,
                 warm: bool = False) -> list[ShapeSolution]:
    """:func:`solve_shape` of many samples at once (the ``static`` command's solve).

    Samples that read the same set of sensors are stacked, up to :data:`BATCH` at a time, and
    every Gauss–Newton step runs for the whole stack: one model evaluation per sensor group for all
    the states, one batched linear solve.  Each sample keeps its own damping, step length and
    convergence test (the per-sample rule of the module docstring, step for step); a sample that
    has converged leaves the stack.  ``x0``: initial states (B, n) or (n,) (default: straight).
    Each result equals the per-sample solve of that sample from the same start.

    ``warm`` (samples in time order, no ``x0``): every :data:`STRIDE`-th sample is solved from the
    straight shape first, then every other sample from the solution of the first-pass sample just
    before it (a near shape: fewer steps), in a second batched pass.
    """
    suite = _suite(robot)
    layout = suite.layout
    n = layout.size
    mu0, P0 = layout.prior()
    Lam = np.asarray(np.linalg.inv(P0) if prior else np.zeros_like(P0), dtype=float)
    X0 = np.zeros((len(samples), n))
    if x0 is not None:  # robot states, or ones with the strains too
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        k = min(x0.shape[1], n)
        X0[:, :k] = x0[:, :k]
    index = {nm: i for i, nm in enumerate(suite.names)}
    sigma = np.concatenate([m.sigma for m in suite.models]) if suite.models else np.zeros(0)
    Zs = np.zeros((len(samples), len(index)))
    Wt = np.zeros((len(samples), len(index)))
    for k, r in enumerate(samples):
        for _, names, zg in suite.split(r).groups:  # the usable readings (the estimators' one rule)
            cols = [index[nm] for nm in names]
            Zs[k, cols] = zg
            Wt[k, cols] = 1.0 / sigma[cols]
    out: list[ShapeSolution | None] = [None] * len(samples)
    # which samples to solve in each pass: all at once, or (warm) every STRIDE-th first
    passes = [np.arange(len(samples))]
    if warm and x0 is None and len(samples) > STRIDE:
        first = np.arange(0, len(samples), STRIDE)
        passes = [first, np.setdiff1d(np.arange(len(samples)), first)]
    for p, rows in enumerate(passes):
        if p:  # warm start from the solution of the first pass just before each sample
            src = (rows // STRIDE) * STRIDE
            X0[rows] = np.stack([out[j].state for j in src.tolist()])  # type: ignore[union-attr]  # solved: not None
        for c0 in range(0, len(rows), BATCH):
            sel = rows[c0:c0 + BATCH]
            sols = _gauss_newton(_Batch(suite, Zs[sel], Wt[sel]), X0[sel], mu0, Lam, layout, max_iterations, tol)
            for j, sol in zip(sel.tolist(), sols):
                out[j] = sol
    return [sol for sol in out if sol is not None]


def _gauss_newton(batch: _Batch, X: Array, mu0: Array, Lam: Array, layout: StateLayout, max_iterations: int,
                  tol: float) -> list[ShapeSolution]:
    """The module docstring's Gauss–Newton with backtracking and damping, for a stack of samples.

    Each sample runs the per-sample rule step for step: iterations, damping trials (each from the
    full step), step halvings.  The samples are at different points of it (one halving its third
    step, another starting its next iteration), so each round gives every unfinished sample its
    next trial point and evaluates all of them in one batched model call; a sample then accepts
    (``f`` does not rise), halves its step, raises its damping or stops, as the rule says.
    """
    B, n = X.shape
    Z, Wt = batch.z, batch.wt
    eye = np.eye(n)

    def cost_of(Xv: Array, rows: IntArray, h: Array) -> Array:
        w = (Z[rows] - h) * Wt[rows]
        d = Xv - mu0
        f: Array = 0.5 * (np.einsum("bi,bi->b", w, w) + np.einsum("bi,ij,bj->b", d, Lam, d))
        return f

    h, H = batch.evaluate(X)
    f = cost_of(X, np.arange(B), h)
    lam = np.zeros(B)
    converged = np.zeros(B, dtype=bool)
    its = np.zeros(B, dtype=int)
    it = np.ones(B, dtype=int)
    trial = np.zeros(B, dtype=int)
    halvings = np.zeros(B, dtype=int)
    step = np.ones(B)
    dx = np.zeros((B, n))
    A = np.zeros((B, n, n))
    g = np.zeros((B, n))
    need_normal = np.ones(B, dtype=bool)  # at the start of an iteration: the normal equations at x
    need_step = np.ones(B, dtype=bool)  # at the start of a damping trial: the full step
    active = np.arange(B) if max_iterations >= 1 else np.zeros(0, dtype=int)
    while len(active):
        k = active[need_normal[active]]
        if len(k):
            its[k] = it[k]
            Hw = H[k] * Wt[k][..., None]
            A[k] = np.einsum("bmi,bmj->bij", Hw, Hw) + Lam
            g[k] = np.einsum("bmi,bm->bi", Hw, (Z[k] - h[k]) * Wt[k]) - (X[k] - mu0) @ Lam.T
            need_normal[k] = False
        k = active[need_step[active]]
        if len(k):
            Ak = A[k]
            M = Ak + lam[k, None, None] * ((np.einsum("bii->bi", Ak) + 1e-12)[:, :, None] * eye)
            dx[k] = _solve(M, g[k])
            step[k] = 1.0
            halvings[k] = 0
            need_step[k] = False
            first = k[trial[k] == 0]  # a new iteration: can its step lower f by more than rounding?
            pred = 0.5 * np.einsum("bi,bi->b", g[first], dx[first])
            floor = first[~(pred > COST_RESOLUTION * np.abs(f[first]))]
            if len(floor):  # converged to the resolution of f (the step is left untaken)
                converged[floor] = True
                active = np.setdiff1d(active, floor, assume_unique=True)
                if not len(active):
                    break
        xt = X[active] + step[active, None] * dx[active]
        ht = batch.values(xt)
        ft = cost_of(xt, active, ht)
        ok = ft <= f[active]  # (the Armijo term of the per-sample rule is <= 0: f_new <= f decides)
        a = active[ok]
        small = np.max(np.abs(step[a, None] * dx[a]), axis=1) if n else np.zeros(len(a))
        X[a], f[a] = xt[ok], ft[ok]
        if len(a):
            h[a], H[a] = batch.evaluate(X[a])  # the Jacobian at the accepted point only
        lam[a] = np.where(lam[a] > MIN_DAMPING, lam[a] / 10.0, 0.0)
        done = small < tol
        converged[a[done]] = True
        nxt = a[~done]
        it[nxt] += 1
        need_normal[nxt] = need_step[nxt] = True
        trial[nxt] = 0
        finished = [a[done], nxt[it[nxt] > max_iterations]]
        r = active[~ok]  # backtracking step-length safeguard, then the Levenberg–Marquardt fallback
        step[r] *= 0.5
        halvings[r] += 1
        out_of_steps = r[halvings[r] >= BACKTRACKING_STEPS]
        trial[out_of_steps] += 1
        lam[out_of_steps] = np.maximum(MIN_DAMPING, 10.0 * lam[out_of_steps])
        need_step[out_of_steps] = True
        finished.append(out_of_steps[trial[out_of_steps] >= DAMPING_TRIALS])  # no step lowers f: it ends
        active = np.setdiff1d(active, np.concatenate(finished), assume_unique=True)
    Hw = H * Wt[..., None]
    A = np.einsum("bmi,bmj->bij", Hw, Hw) + Lam
    s = np.linalg.svd(A, compute_uv=False)
    if s.size and np.any(s[:, -1] <= s[:, 0] * RANK_RTOL):
        raise ObservabilityError(
            "the readings leave part of the state unobservable; solve with prior=True "
            "(or run 'iscr-fusion analyze' to see which modes)")
    cov = np.linalg.inv(A)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    nq = layout.n_q
    W = (Z - h) * Wt
    used = Wt > 0
    out = []
    for b in range(B):
        x, P = X[b], cov[b]
        strain = {nm: (float(x[i]), float(np.sqrt(P[i, i]))) for nm, i in layout.strain_index.items()}
        out.append(ShapeSolution(x[:nq].copy(), P[:nq, :nq].copy(), int(its[b]), bool(converged[b]), float(f[b]),
                                 layout.names[:nq], W[b][used[b]], strain, x.copy(), P.copy(), list(layout.names)))
    return out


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
