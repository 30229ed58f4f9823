"""Weakly observable directions of the state, and how a description pins them.

A direction ``v`` of the robot state is *unobserved to first order* when every reading of the
recording is blind to it at the straight shape: ``H v = 0`` for the stacked noise-whitened
Jacobian ``H`` of the sensors that report (``iscr-fusion analyze`` reports the strings' null
space the same way).  The readings then see it only through second-order terms of a bent shape,
so an estimator with a random-walk or constant-velocity model drifts along it as far as its
process noise lets it.  :func:`weak_directions` finds these and, beyond them, the direction
that carries most of the tip's uncertainty per unit of information the readings give: the
leading generalised eigenvector of ``(J_p^T J_p, H^T H + P0^-1)``, with ``J_p`` the tip-position
Jacobian at the recording's mean shape.

Pinning (:func:`pin_weak_directions`): a direction dominated by a curvature component whose
highest Chebyshev mode is all that carries it is dropped (``modes`` one less); otherwise the
component's ``process_sigma`` is scaled by :data:`PIN_PROCESS_FACTOR` and its ``prior_sigma`` by
:data:`PIN_PRIOR_FACTOR`, so the estimate stays near the prior there.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._typing import Array
from ..kinematics.robot import Robot
from .models import SensorSuite, StateLayout
from .types import Measurement

RANK_TOL = 1e-6
"""A whitened singular value below this fraction of the largest is blind (first order)."""
TIP_SHARE = 0.5
"""A direction that carries more than this share of the tip-position variance is reported."""
PIN_PROCESS_FACTOR = 0.01
PIN_PRIOR_FACTOR = 0.1
COMPONENTS = ("bending u_x", "bending u_y", "twist u_z")


@dataclass
class WeakDirection:
    """A weakly observable direction: ``vector`` over ``names`` (unit norm), ``kind`` (``unobserved``
    to first order, or ``tip-dominant``), ``segment`` and ``component`` (0, 1, 2 for u_x, u_y, u_z:
    the curvature component that carries most of it; -1 for a joint), ``share`` of the tip-position
    variance along it, ``singular`` its whitened singular value."""

    vector: Array
    names: list[str]
    kind: str
    segment: str
    component: int
    share: float
    singular: float

    def describe(self) -> str:
        terms = " ".join(f"{v:+.2f} {n}" for v, n in zip(self.vector, self.names) if abs(v) > 0.1)
        what = COMPONENTS[self.component] if self.component >= 0 else "joint"
        how = ("unobserved by the readings to first order" if self.kind == "unobserved"
               else f"carries {100 * self.share:.0f}% of the tip-position variance")
        return f"{self.segment}: {what}-dominated direction ({terms}) {how}"


def _reporting(robot: Robot, measurements: Sequence[Measurement] | None) -> set[str] | None:
    if measurements is None:
        return None
    return {n for m in measurements for n in m.readings}


def weak_directions(robot: Robot, measurements: Sequence[Measurement] | None = None,
                    x: Array | None = None, reporting: set[str] | None = None) -> list[WeakDirection]:
    """The directions the readings do not see to first order (at the straight shape; sensors
    restricted to those that report in ``measurements``, or to the names ``reporting``), then the
    tip-dominant direction at ``x`` (default: the straight shape) when it carries more than
    ``TIP_SHARE`` of the tip variance."""
    layout = StateLayout(robot, axial_strain=False)
    suite = SensorSuite(layout)
    if reporting is None:
        reporting = _reporting(robot, measurements)
    n = robot.state_size
    info = np.zeros((n, n))
    x0 = np.zeros(n)
    for m in suite.models:
        names = [nm for nm in m.names if reporting is None or nm in reporting]
        if names:
            e = m.evaluate(x0, names)
            Hw = e.H[:, :n] / e.sigma[:, None]
            info += Hw.T @ Hw
    out: list[WeakDirection] = []
    w, V = np.linalg.eigh(info)
    scale = max(float(w.max()), 1e-300)
    for i in np.flatnonzero(w < RANK_TOL**2 * scale):
        out.append(_direction(robot, V[:, i], "unobserved", 0.0, float(np.sqrt(max(w[i], 0.0)))))
    order = [e.name for e in robot.elements]
    out.sort(key=lambda d: order.index(d.segment) if d.segment in order else len(order))  # base to tip
    xm = np.zeros(n) if x is None else np.asarray(x, dtype=float)[:n]
    Jp = robot.tip_jacobian(xm)[:3]
    _, P0 = layout.prior()
    A = info + np.linalg.inv(P0[:n, :n])
    # generalised eigenproblem J^T J v = lam A v via A^-1/2
    wa, Va = np.linalg.eigh(A)
    Ais = Va @ np.diag(wa**-0.5) @ Va.T
    M = Ais @ Jp.T @ Jp @ Ais
    lam, U = np.linalg.eigh(0.5 * (M + M.T))
    share = float(lam[-1] / max(lam.sum(), 1e-300))
    v = Ais @ U[:, -1]
    v /= np.linalg.norm(v)
    if share > TIP_SHARE and not any(abs(float(d.vector @ v)) > 0.9 for d in out):
        out.append(_direction(robot, v, "tip-dominant", share, float(np.sqrt(max(v @ info @ v, 0.0)))))
    return out


def _direction(robot: Robot, v: Array, kind: str, share: float, singular: float) -> WeakDirection:
    v = v / np.linalg.norm(v)
    v = v if v[np.argmax(np.abs(v))] > 0 else -v
    weight = {}
    for e in robot.elements:
        sl = robot.slices[e.name]
        weight[e.name] = float(np.sum(v[sl] ** 2))
    elem = max(weight, key=lambda k: weight[k])
    comp = -1
    if elem in [s.name for s in robot.segments]:
        seg = robot.segment(elem)
        c = v[robot.slices[elem]]
        start, best = 0, -1.0
        for k, nm in enumerate(seg.modes):
            wk = float(np.sum(c[start:start + nm] ** 2))
            if wk > best:
                best, comp = wk, k
            start += nm
    return WeakDirection(v, list(robot.state_names), kind, elem, comp, share, singular)


def pin_weak_directions(robot: Robot, measurements: Sequence[Measurement] | None = None,
                        x: Array | None = None, how: str = "auto") -> tuple[Robot, list[str]]:
    """A copy of ``robot`` whose description pins its weakly observable directions, and one line
    per direction (see the module docstring).

    ``how``: ``drop`` (drop the highest mode of the component that carries the direction),
    ``prior`` (tighter process and prior sigma of that component) or ``auto``: drop where that
    mode alone carries the direction, else tighten where one component carries 80% of it, else
    only report it (the description's keys are per component).  The tip-dominant direction is
    pinned only when it is twist-dominated (twist is what a modal model without shear and
    extension absorbs).
    """
    d = copy.deepcopy(robot.description)
    notes: list[str] = []
    for wd in weak_directions(robot, measurements, x):
        if wd.component < 0 or (wd.kind == "tip-dominant" and wd.component != 2):
            if wd.kind == "unobserved":
                notes.append(f"{wd.describe()}: not pinned (a joint: give it an encoder)")
            continue
        e = next(el for el in d["chain"] if el["name"] == wd.segment)
        seg = robot.segment(wd.segment)
        c = wd.vector[robot.slices[wd.segment]]
        start = sum(seg.modes[: wd.component])
        nk = seg.modes[wd.component]
        comp = c[start:start + nk]
        total = float(np.sum(c**2))
        top = comp[-1] ** 2 > 0.8 * total
        one = float(np.sum(comp**2)) > 0.8 * total
        if (how == "drop" or (how == "auto" and top)) and e["modes"][wd.component] > 0 and sum(e["modes"]) > 1:
            e["modes"][wd.component] -= 1
            notes.append(f"{wd.describe()}: dropped mode {COMPONENTS[wd.component]} T_{nk - 1} (modes {e['modes']})")
        elif how == "prior" or (how == "auto" and one):
            e["process_sigma"][wd.component] *= PIN_PROCESS_FACTOR
            e["prior_sigma"][wd.component] *= PIN_PRIOR_FACTOR
            notes.append(f"{wd.describe()}: {COMPONENTS[wd.component]} process_sigma x{PIN_PROCESS_FACTOR:g}, "
                         f"prior_sigma x{PIN_PRIOR_FACTOR:g}")
        else:
            notes.append(f"{wd.describe()}: not pinned (it mixes components; add a helical or mid-length string)")
    return Robot.from_dict(d), notes


def mean_state(means: Sequence[Array], n_q: int) -> Array:
    """The mean robot state of a run (where the tip-dominant direction is evaluated)."""
    out: Array = np.mean(np.stack([np.asarray(m)[:n_q] for m in means]), axis=0)
    return out


@dataclass(frozen=True)
class Conditioning:
    """The constant-velocity smoother's conditioning prior: zero mean along the columns of ``V``
    (n, m), with standard deviations ``sigma`` (m,) (the layout's prior along each): per direction
    the readings do not see, that direction of ``q`` and the same direction of its rate."""

    V: Array
    sigma: Array

    @property
    def C(self) -> Array:
        """The prior's whitened rows ``diag(1/sigma) V^T`` (m, n)."""
        out: Array = (self.V / self.sigma).T
        return out

    @property
    def directions(self) -> int:
        """Unobserved directions of ``q`` (each comes with its rate)."""
        return int(self.V.shape[1]) // 2

    def describe(self) -> str:
        """The summary's line."""
        return (f"prior along {self.directions} direction(s) the readings do not see to first order, and their "
                "rates, at every state")


def conditioning_directions(layout: StateLayout, measurements: Sequence[Measurement]) -> Conditioning | None:
    """For the constant-velocity smoother: the directions of the estimation state (an unobserved
    direction of ``q``, to first order, by the sensors that report in ``measurements``, and the same
    direction of its rate) with the prior's standard deviation along each, or None when the
    readings see every direction to first order (or the motion is a random walk).

    A prior factor along them at every state keeps each state determined: without it an
    unobserved mode and its rate are tied only by the process factors to the prior of the first
    state, and the information matrix has a condition number near ``1e11``."""
    if layout.motion != "constant_velocity":
        return None
    dirs = [d for d in weak_directions(layout.robot, measurements) if d.kind == "unobserved"]
    if not dirs:
        return None
    n, N = layout.n_q, layout.size
    _, P0 = layout.prior()
    cols, sig = [], []
    for d in dirs:
        for off in (0, n):  # the mode, then its rate
            v = np.zeros(N)
            v[off:off + n] = d.vector
            cols.append(v)
            sig.append(float(np.sqrt(v @ P0 @ v)))
    return Conditioning(np.stack(cols, axis=1), np.array(sig))


def indeterminate_message(gtsam_message: str, times: Sequence[int], motion: str) -> str:
    """One line for a marginal covariance gtsam cannot compute, naming the state (``x<k>``, its time)."""
    import re
    hit = re.search(r"\bx(\d+)\b", gtsam_message)
    where = "a state"
    if hit:
        k = int(hit.group(1))
        t = f", t = {(times[k] - times[0]) * 1e-9:.3f} s" if 0 <= k < len(times) else ""
        where = f"state {k}{t}"
    return (f"smoother ({motion}): the marginal covariance of {where} cannot be computed: the readings and the "
            "prior leave it indeterminate (run iscr-fusion analyze; pin the unobserved direction in the "
            "description, or use --motion random_walk)")
