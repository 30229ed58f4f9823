"""Noise parameters learnt from a recording: maximum innovation likelihood (``iscr-fusion tune``).

Parameters
----------
Every parameter is a scale ``exp(u)`` on a group of sigmas of the description, ``u`` bounded to
``+-log(BOUND)`` (so a sigma can never become zero or negative):

* ``process``: one scale per coefficient group (``u_x``, ``u_y``, ``u_z``) of every segment's
  ``process_sigma``, one per revolute joint's ``process_sigma`` and one per segment's
  ``axial_strain_process_sigma`` (segments whose strain is estimated);
* ``sensors``: one scale per sensor group's ``sigma`` (a segment's strings, a segment's tendons;
  ``encoder_sigma`` of all joints), keeping the ratios within the group;
* ``bias``: one scale per segment's tendon ``bias_sigma`` (with ``tendon_bias`` only);
* ``motion``: random walk or constant velocity, whichever has the higher maximised likelihood
  (both have the same parameters, so the likelihoods compare directly).

A parameter whose sigmas no reading of the recording depends on (a sensor group without
readings, a joint without encoder readings, a segment without string or tendon readings) is
left out and reported as such; one that the likelihood does not determine (its standard
deviation from the curvature above ``UNDETERMINED_STD`` in ``u``) is reset to its hand-set
value and reported.

Method
------
The objective is the EKF's innovation log-likelihood (:mod:`iscr_fusion.estimation.likelihood`).
Readings that the EKF's gate rejects are left out of every evaluation (so that the objective is
smooth): those rejected at the hand-set noise, then those rejected at the tuned noise.  The EKF is
linearised along its own prior means; on that linear model the log-likelihood, its exact gradient
and its Fisher information (carried along the filter), or the RTS smoother's statistics (the
gradient by Fisher's identity, and the EM update), cost no kinematics, so the optimiser runs on it,
starting on a few windows of the recording; the EKF is then re-run at the optimum and
re-linearised until the scales move less than their tolerance.  The parameter uncertainty is the
inverse Fisher information (the expected curvature of the log-likelihood) at the optimum.

Fisher scoring is the default.  Measured side by side (``benchmarks/bench_tune.py --methods``,
default robot, 10 s at 20 Hz, both motion models): scoring 2.8 s (40 linearised evaluations),
L-BFGS-B with the smoother's exact gradient 9.6 s (147) to the same optimum, EM 21.1 s (813) and
still 1.5 below it (EM's rate falls with the fraction of information the states hide).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from .._typing import Array, IntArray
from ..conventions import DEFAULT_GATE, MOTIONS, TUNE_METHODS, TUNE_PARAMS
from ..kinematics.robot import Robot
from .likelihood import Linearization, PassResult, Problem, Statistics, ekf_pass
from .models import StateLayout
from .types import Measurement

PARAMS = TUNE_PARAMS
"""What ``tune`` may estimate (``--params``)."""
BOUND = 1e3
"""A scale stays within ``[1 / BOUND, BOUND]`` times the hand-set sigma."""
SCALE_TOL = 1e-2
"""Outer iterations stop when no log-scale moves more than this."""
MAX_OUTER = 5
REGATE_MIN = 10
REGATE_FRACTION = 1e-3
"""Readings whose gate decision changes at the tuned noise before the fit is repeated: at least
``REGATE_MIN`` and this fraction of the readings."""
"""Re-linearisations of the EKF at most."""
MAX_INNER = 200
"""Optimiser iterations per linearisation at most."""
UNDETERMINED_STD = 1.0
"""A parameter whose log-scale standard deviation exceeds this (a factor e) is not determined."""
PRIOR_LOG_STD = 1.0
"""The weak log-normal prior of every scale: ``u ~ N(0, PRIOR_LOG_STD^2)`` (a factor e for one
standard deviation).  With Fisher information ``I`` in ``u`` it moves a scale's log from the
maximum-likelihood value by the fraction ``1 / (1 + I)``: below 1% for any parameter that the
recording determines to 10%; where the recording carries almost no information it keeps the
optimiser from crawling along a flat likelihood to a bound (and the parameter is then reported
as not determined and left at its hand-set value)."""
ONE_SIDED_DROP = 0.5
"""A parameter bounded from one side only is set where the likelihood is this much below its
maximum (the one-sided 1-sigma limit)."""
ONE_SIDED_STEPS = 8
"""Bisection steps of that search (in a log-scale range of ``2 log(BOUND)``: to about 5%)."""
LR_THRESHOLD = 1.92
"""Half the 95% chi-square quantile with 1 dof: a likelihood drop below it is not significant."""
METHODS = TUNE_METHODS
FTOL = 1e-11
"""L-BFGS-B: relative change of the log-likelihood at which it stops."""
GTOL = 1e-7
"""L-BFGS-B: largest gradient component per reading at which it stops."""


CHANGED = ("tuned", "at bound", "bounded")
"""Statuses of a parameter whose tuned value is written."""


@dataclass
class NoiseParameter:
    """One scale of the description's sigmas.

    ``name`` as shown (``seg1 process_sigma u_x``), ``kind`` (process, strain, sensors, bias), ``element``
    (segment or joint; ``encoders`` for the encoder group), ``component`` (0, 1, 2 for a segment's
    ``u_x``, ``u_y``, ``u_z``; else -1), ``states`` (estimation-state indices it scales), ``group``
    (sensor-group index, or -1), ``sigmas`` the hand-set sigmas it scales, ``unit``.
    """

    name: str
    kind: str
    element: str
    component: int
    states: IntArray
    group: int
    sigmas: Array
    unit: str


@dataclass
class ParameterResult:
    """A parameter's outcome: ``scale`` (1 when unchanged), ``std`` of its log-scale (the relative
    standard deviation of the sigma; inf when not determined), ``status`` (``tuned``, ``at bound``,
    ``no information``, ``not determined``) and ``note``."""

    parameter: NoiseParameter
    scale: float = 1.0
    std: float = float("inf")
    status: str = "tuned"
    note: str = ""

    @property
    def before(self) -> Array:
        return self.parameter.sigmas

    @property
    def after(self) -> Array:
        out: Array = self.parameter.sigmas * self.scale
        return out


@dataclass
class MotionFit:
    """The optimum under one motion model."""

    motion: str
    loglik_before: float
    loglik: float
    u: Array
    passes: int
    evaluations: int


@dataclass
class TuneResult:
    """Everything ``tune`` found; :meth:`format` is the summary, :meth:`description` the tuned description."""

    robot: Robot
    motion_before: str
    motion: str
    tendon_bias: bool
    params: list[ParameterResult]
    loglik_before: float
    loglik_after: float
    fits: dict[str, MotionFit]
    group_names: list[str]
    nis_before: Array
    nis_after: Array
    dof: IntArray
    readings: int
    rejected: int
    method: str
    elapsed_s: float
    motion_tuned: bool
    notes: list[str] = field(default_factory=list)

    @property
    def tuned(self) -> list[ParameterResult]:
        """The parameters whose value changed."""
        return [p for p in self.params if p.status in CHANGED]

    def description(self) -> dict[str, Any]:
        """The robot's validated description with the tuned sigmas (and ``motion``), for ``Robot.from_dict``."""
        import copy
        d = copy.deepcopy(self.robot.description)
        for key, value in self.edits():
            element, attr = key
            if element == "":
                d[attr] = value
                continue
            for e in d["chain"]:
                if e["name"] == element:
                    e[attr] = value
                for kind in ("strings", "tendons"):
                    for p in e.get(kind, []):
                        if p["name"] == element:
                            p[attr] = value
        return d

    def tuned_robot(self) -> Robot:
        """The robot with the tuned noise."""
        return Robot.from_dict(self.description())

    def edits(self) -> list[tuple[tuple[str, str], Any]]:
        """``((element or sensor name, key), value)`` of every changed value (``("", "motion")`` for
        the motion model); segment ``process_sigma`` as its three components."""
        out: list[tuple[tuple[str, str], Any]] = []
        seg_process: dict[str, list[float]] = {}
        for pr in self.tuned:
            p = pr.parameter
            if p.kind == "process" and p.component >= 0:
                base = seg_process.setdefault(p.element, list(_described(self.robot, p.element)["process_sigma"]))
                base[p.component] = float(base[p.component] * pr.scale)
            elif p.kind == "process":
                out.append(((p.element, "process_sigma"), float(p.sigmas[0] * pr.scale)))
            elif p.kind == "strain":
                out.append(((p.element, "axial_strain_process_sigma"), float(p.sigmas[0] * pr.scale)))
            elif p.kind == "sensors" and p.element == "encoders":
                for j, s in zip(self.robot.joints, p.sigmas):
                    out.append(((j.name, "encoder_sigma"), float(s * pr.scale)))
            else:
                seg = self.robot.segment(p.element)
                paths = seg.tendons.paths if (p.kind == "bias" or "tendons" in p.name) else seg.strings.paths
                key = "bias_sigma" if p.kind == "bias" else "sigma"
                with_value = [q for q in paths if (q.bias_sigma if p.kind == "bias" else q.sigma) is not None]
                for q, s in zip(with_value, p.sigmas):
                    out.append(((q.name, key), float(s * pr.scale)))
        for name, vals in seg_process.items():
            out.append(((name, "process_sigma"), vals))
        if self.motion != self.robot.description.get("motion", "random_walk"):
            out.append((("", "motion"), self.motion))
        return out

    def format(self) -> str:
        """The terminal summary: parameters, likelihood, NIS per group."""
        from scipy.stats import chi2
        lines = [f"tune: {self.readings} readings ({self.rejected} rejected by the gate), "
                 f"method {self.method}, {self.elapsed_s:.1f} s"]
        for m, f in self.fits.items():
            hand = f"{f.loglik_before:.1f} (hand-set) -> " if np.isfinite(f.loglik_before) else ""
            lines.append(f"  motion {m}: log-likelihood {hand}{f.loglik:.1f} tuned "
                         f"({f.passes} EKF passes, {f.evaluations} linearised evaluations)")
        chosen = "chosen by likelihood" if self.motion_tuned else "as given"
        lines.append(f"  motion model: {self.motion} ({chosen}); log-likelihood {self.loglik_before:.1f} -> "
                     f"{self.loglik_after:.1f} (+{self.loglik_after - self.loglik_before:.1f})")
        lines.append(f"  {'parameter':34s} {'hand-set':>12s} {'tuned':>12s} {'scale':>8s} {'+-1 sd':>8s}  status")
        for pr in self.params:
            p = pr.parameter
            sd = f"{100 * pr.std:.1f}%" if np.isfinite(pr.std) else "-"
            lines.append(f"  {p.name:34s} {_fmt(p.sigmas):>12s} {_fmt(pr.after):>12s} {pr.scale:8.3g} {sd:>8s}  "
                         f"{pr.status}{': ' + pr.note if pr.note else ''}")
        lines.append(f"  NIS per dof by sensor group (hand-set {self.motion_before} -> tuned {self.motion}):")
        for g, nm in enumerate(self.group_names):
            if self.dof[g] == 0:
                lines.append(f"    {nm:20s} no readings")
                continue
            lo, hi = (float(v) for v in np.asarray(chi2.ppf([0.025, 0.975], self.dof[g])) / self.dof[g])
            ok = "inside" if lo <= self.nis_after[g] <= hi else "outside"
            lines.append(f"    {nm:20s} {self.nis_before[g]:8.3f} -> {self.nis_after[g]:8.3f}  "
                         f"(95% band {lo:.3f}..{hi:.3f}, {ok}; {self.dof[g]} readings)")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _described(robot: Robot, name: str) -> dict[str, Any]:
    """The validated description of the chain element ``name``."""
    for e in robot.description["chain"]:
        if e["name"] == name:
            out: dict[str, Any] = e
            return out
    raise KeyError(name)


def _fmt(v: Array) -> str:
    v = np.atleast_1d(v)
    if np.allclose(v, v[0], rtol=1e-9):
        return f"{v[0]:.4g}"
    return f"{v.min():.3g}..{v.max():.3g}"


# ---------------------------------------------------------------------- parameters
def parameters(layout: StateLayout, problem: Problem, kinds: set[str]
               ) -> tuple[list[NoiseParameter], list[tuple[NoiseParameter, str]]]:
    """The noise parameters of ``kinds`` and, for each left out, why (no reading depends on it)."""
    robot = layout.robot
    n = layout.n_q
    cv = layout.motion == "constant_velocity"
    counts = dict(zip(problem.group_names, problem.counts.tolist()))
    encoder_counts = _encoder_counts(problem, robot)
    out: list[NoiseParameter] = []
    skipped: list[tuple[NoiseParameter, str]] = []
    for e in robot.elements:
        sl = robot.slices[e.name]
        if "process" in kinds and e in robot.joints:
            states = np.array([sl.start] + ([sl.start + n] if cv else []), dtype=np.int64)
            p = NoiseParameter(f"{e.name} process_sigma", "process", e.name, -1, states, -1,
                               np.atleast_1d(e.process_sigma).astype(float), _unit(cv, "rad"))
            if encoder_counts.get(e.name, 0):
                out.append(p)
            else:
                skipped.append((p, f"no encoder readings of {e.name}"))
        if e in robot.joints:
            continue
        seg = robot.segment(e.name)
        if "process" in kinds:
            seen = counts.get(f"{seg.name} strings", 0) + counts.get(f"{seg.name} tendons", 0)
            start = sl.start
            for c, (axis, k) in enumerate(zip("xyz", seg.modes)):
                if k == 0:
                    continue
                idx = np.arange(start, start + k)
                start += k
                states = np.concatenate([idx, idx + n]) if cv else idx
                p = NoiseParameter(f"{seg.name} process_sigma u_{axis}", "process", seg.name, c,
                                   states.astype(np.int64), -1, seg.process_sigma[idx - sl.start], _unit(cv, "1/m"))
                if seen:
                    out.append(p)
                else:
                    skipped.append((p, f"no string or tendon readings of {seg.name}"))
        if "process" in kinds and seg.name in layout.strain_index:
            p = NoiseParameter(f"{seg.name} axial_strain_process_sigma", "strain", seg.name, -1,
                               np.array([layout.strain_index[seg.name]], dtype=np.int64), -1,
                               np.array([seg.axial_strain_process_sigma]), "1/sqrt(s)")
            if counts.get(f"{seg.name} strings", 0) + counts.get(f"{seg.name} tendons", 0):
                out.append(p)
            else:
                skipped.append((p, f"no string or tendon readings of {seg.name}"))
        if "sensors" in kinds:
            for kind, paths in (("strings", seg.strings), ("tendons", seg.tendons)):
                if not len(paths):
                    continue
                g = problem.group_names.index(f"{seg.name} {kind}")
                p = NoiseParameter(f"{seg.name} {kind} sigma", "sensors", seg.name, -1, np.zeros(0, dtype=np.int64),
                                   g, paths.sigmas.copy(), "m")
                if counts[p.name.rsplit(" ", 1)[0]]:
                    out.append(p)
                else:
                    skipped.append((p, f"no readings of {seg.name} {kind}"))
        if "bias" in kinds:
            have = [q for q in seg.tendons.paths if q.bias_sigma is not None]
            if not have:
                continue
            p = NoiseParameter(f"{seg.name} tendons bias_sigma", "bias", seg.name, -1,
                               np.array([layout.bias_index[q.name] for q in have if q.name in layout.bias_index],
                                        dtype=np.int64), -1,
                               np.array([float(q.bias_sigma) for q in have if q.bias_sigma is not None]), "m/sqrt(s)")
            if not layout.tendon_bias:
                skipped.append((p, "biases are not estimated (no tendon_bias / --tendon-bias)"))
            elif not counts.get(f"{seg.name} tendons", 0):
                skipped.append((p, f"no readings of {seg.name} tendons"))
            else:
                out.append(p)
    if "sensors" in kinds and robot.joints:
        g = problem.group_names.index("encoders")
        p = NoiseParameter("encoders encoder_sigma", "sensors", "encoders", -1, np.zeros(0, dtype=np.int64), g,
                           np.array([j.encoder_sigma for j in robot.joints]), "rad")
        if counts["encoders"]:
            out.append(p)
        else:
            skipped.append((p, "no encoder readings"))
    return out, skipped


def _unit(cv: bool, base: str) -> str:
    return f"{base}/s^1.5" if cv else f"{base}/sqrt(s)"


def _encoder_counts(problem: Problem, robot: Robot) -> dict[str, int]:
    out: dict[str, int] = {}
    joints = set(robot.joint_names)
    for st in problem.steps:
        for model, names, _, _ in st.groups:
            if model.kind == "encoders":
                for nm in names:
                    if nm in joints:
                        out[nm] = out.get(nm, 0) + 1
    return out


def scales(layout: StateLayout, n_groups: int, params: list[NoiseParameter], u: Array) -> tuple[Array, Array]:
    """State scales ``d`` (n,) and group scales ``r`` (G,) for log-scales ``u``."""
    d = np.ones(layout.size)
    r = np.ones(n_groups)
    for p, ui in zip(params, u):
        if p.kind == "sensors":
            r[p.group] = np.exp(ui)
        else:
            d[p.states] = np.exp(ui)
    return d, r


def gradient(params: list[NoiseParameter], st: Statistics) -> Array:
    """``d loglik / du`` from the smoother statistics (Fisher's identity)."""
    g = np.zeros(len(params))
    for i, p in enumerate(params):
        if p.kind == "sensors":
            g[i] = st.sensor[p.group] - st.count[p.group]
            continue
        S = p.states
        g[i] = st.process[np.ix_(S, S)].sum() - len(S) * st.steps
        if p.kind == "bias":
            g[i] += st.prior[S].sum() - len(S)
    return g


def em_step(params: list[NoiseParameter], st: Statistics, u: Array, w: float = 0.0) -> Array:
    """One EM update of the log-scales: each scale^2 times its mean normalised square (with the
    prior ``-w u^2 / 2``: the M-step's maximum, one Newton step on its concave objective)."""
    out = u.copy()
    for i, p in enumerate(params):
        if p.kind == "sensors":
            num, den = st.sensor[p.group], st.count[p.group]
        else:
            S = p.states
            num = st.process[np.ix_(S, S)].sum()
            den = len(S) * st.steps
            if p.kind == "bias":
                num += st.prior[S].sum()
                den += len(S)
        if den > 0 and num > 0:
            out[i] = u[i] + 0.5 * np.log(num / den)
            if w:  # M-step objective -den v - num exp(-2 (v - u)) / 2 - w v^2 / 2: one Newton step
                v = out[i]
                f1 = -den + num * np.exp(-2.0 * (v - u[i])) - w * v
                f2 = -2.0 * num * np.exp(-2.0 * (v - u[i])) - w
                out[i] = v - f1 / f2
    return out


# ---------------------------------------------------------------------- optimisation
def masks(layout: StateLayout, n_groups: int, params: list[NoiseParameter]) -> tuple[Array, Array]:
    """Per parameter, the states (p, n) and sensor groups (p, G) its scale multiplies (0/1)."""
    sm = np.zeros((len(params), layout.size))
    gm = np.zeros((len(params), n_groups))
    for i, p in enumerate(params):
        if p.kind == "sensors":
            gm[i, p.group] = 1.0
        else:
            sm[i, p.states] = 1.0
    return sm, gm


class _Objective:
    """The linearised log-likelihood in ``u`` plus the weak prior ``-1/2 |u / PRIOR_LOG_STD|^2``:
    value, exact gradient and Fisher information (scoring), or the RTS-smoother statistics
    (EM, L-BFGS-B)."""

    def __init__(self, lin: Linearization, layout: StateLayout, params: list[NoiseParameter],
                 fixed: Sequence[tuple[NoiseParameter, float]] = ()) -> None:
        self.lin, self.layout, self.params = lin, layout, params
        self.base = scales(layout, lin.n_groups, [p for p, _ in fixed], np.array([v for _, v in fixed]))
        self.masks = masks(layout, lin.n_groups, params)
        self.per = 1.0 / max(lin.readings, 1)
        self.evaluations = 0
        self.info: Array | None = None
        self.w = 1.0 / PRIOR_LOG_STD**2

    def scales(self, u: Array) -> tuple[Array, Array]:
        d, r = scales(self.layout, self.lin.n_groups, self.params, u)
        return d * self.base[0], r * self.base[1]

    def score(self, u: Array) -> tuple[float, Array, Array]:
        self.evaluations += 1
        ll, g, info = self.lin.score(*self.scales(u), *self.masks)
        self.info = info
        return ll - 0.5 * self.w * float(u @ u), g - self.w * u, info + self.w * np.eye(len(u))

    def loglik(self, u: Array) -> float:
        self.evaluations += 1
        return self.lin.loglik(*self.scales(u)) - 0.5 * self.w * float(u @ u)

    def stats(self, u: Array) -> Statistics:
        self.evaluations += 1
        return self.lin.statistics(*self.scales(u))

    def penalised(self, u: Array) -> tuple[float, Array]:
        """Log-likelihood plus prior and its gradient from the smoother statistics."""
        st = self.stats(u)
        return st.loglik - 0.5 * self.w * float(u @ u), gradient(self.params, st) - self.w * u

    def __call__(self, u: Array) -> tuple[float, Array]:
        f, g = self.penalised(u)
        return -f * self.per, -g * self.per

    def tolerance(self) -> Array:
        """How far a re-linearisation may move each scale and still confirm the optimum:
        ``SCALE_TOL``, or a quarter of its standard deviation when that is larger."""
        tol = np.full(len(self.params), SCALE_TOL)
        if self.info is not None:
            tol = np.maximum(tol, 0.25 * _std(self.info + self.w * np.eye(len(self.params))))
        return tol


COARSE_STEPS = 600
"""Updates in all of the windows of the linearisation that give the optimiser its start."""
COARSE_WINDOWS = 6
"""Windows, evenly spread over the recording."""
MAX_STEP = 1.0
"""Largest change of a log-scale in one scoring step (a factor e^2)."""
GAIN_TOL = 0.1
"""Scoring stops when a step raises (or would raise) the log-likelihood by less than this: a
change far below the 1.92 of a significant one, and below a third of a standard deviation for a
parameter the recording determines well."""
STEP_HALVINGS = 20
"""Step halvings of a scoring step that lowers the likelihood, at most."""


def _scoring(obj: _Objective, u0: Array, lim: float) -> Array:
    """Fisher scoring with step halving, projected on the bounds; stops when a step would gain
    less than ``GAIN_TOL`` in log-likelihood (flat directions are not crawled along)."""
    u = u0.copy()
    ll, g, info = obj.score(u)
    for _ in range(MAX_INNER):
        free = ~(((u >= lim - 1e-9) & (g > 0)) | ((u <= -lim + 1e-9) & (g < 0)))
        step = np.zeros_like(u)
        if free.any():
            sub = info[np.ix_(free, free)]
            sub = sub + 1e-9 * np.max(np.abs(np.diag(sub))) * np.eye(int(free.sum()))
            step[free] = np.linalg.lstsq(sub, g[free], rcond=None)[0]
        big = np.max(np.abs(step)) if step.size else 0.0
        if big > MAX_STEP:
            step *= MAX_STEP / big
        if 0.5 * float(g @ step) < GAIN_TOL:
            return u
        for _ in range(STEP_HALVINGS):
            un = np.clip(u + step, -lim, lim)
            lln = obj.loglik(un)
            if lln >= ll:
                break
            step *= 0.5
        else:
            return u
        u = un
        if lln - ll < GAIN_TOL:
            return u
        ll, g, info = obj.score(u)
    return u


def _maximise(obj: _Objective, u0: Array, method: str) -> Array:
    lim = float(np.log(BOUND))
    if method == "scoring":
        return _scoring(obj, u0, lim)
    if method == "em":
        u = u0.copy()
        prev = -np.inf
        for _ in range(MAX_INNER):
            st = obj.stats(u)
            un = np.clip(em_step(obj.params, st, u, obj.w), -lim, lim)
            if np.max(np.abs(un - u)) < 0.1 * SCALE_TOL or st.loglik - prev < 1e-9 * abs(st.loglik):
                return un
            prev = st.loglik
            u = un
        return u
    res = minimize(obj, u0, jac=True, method="L-BFGS-B", bounds=[(-lim, lim)] * len(u0),
                   options={"maxiter": MAX_INNER, "ftol": FTOL, "gtol": GTOL})
    out: Array = np.asarray(res.x, dtype=float)
    return out


@dataclass
class _Run:
    """One motion model's fit: the problem, its parameters, the optimum and the EKF pass there."""

    problem: Problem
    params: list[NoiseParameter]
    skipped: list[tuple[NoiseParameter, str]]
    u: Array
    last: PassResult
    lin: Linearization
    first: PassResult
    passes: int = 0
    held: list[NoiseParameter] = field(default_factory=list)
    fixed: list[tuple[NoiseParameter, float]] = field(default_factory=list)
    """Parameters set at their one-sided limit: no longer optimised, their log-scale applied."""
    evaluations: int = 0


def _fit(run: _Run, method: str, say: Callable[[str], None], coarse_start: bool = True) -> None:
    """Maximise over ``u`` from ``run.u``, re-linearising the EKF at each optimum (updates ``run``).

    With ``coarse_start`` the optimiser first runs on ``COARSE_WINDOWS`` windows of the
    linearisation (about ``COARSE_STEPS`` updates in all).  The EKF is re-run only where the
    optimum moved by more than its tolerance, so the last pass is at the returned ``u``.
    """
    layout = run.problem.layout
    for outer in range(MAX_OUTER):
        if not run.params:
            break
        u = run.u
        if coarse_start and outer == 0 and len(run.lin.steps) > 2 * COARSE_STEPS:
            part = run.lin.windows(COARSE_WINDOWS, COARSE_STEPS // COARSE_WINDOWS)
            coarse = _Objective(part, layout, run.params, run.fixed)
            u = _maximise(coarse, u, method)
            run.evaluations += coarse.evaluations
        obj = _Objective(run.lin, layout, run.params, run.fixed)
        un = _maximise(obj, u, method)
        run.evaluations += obj.evaluations
        moved = float(np.max(np.abs(un - run.u)))
        if np.all(np.abs(un - run.u) < obj.tolerance()):
            break
        run.u = un
        run.last = _pass(run.problem, run.params, un, run.fixed)
        run.passes += 1
        run.lin = Linearization(run.problem, run.last)
        say(f"  {layout.motion}: EKF pass {run.passes}: log-likelihood {run.last.loglik:.1f} "
            f"(scales moved {moved:.2g})")


def _pass(problem: Problem, params: list[NoiseParameter], u: Array,
          fixed: Sequence[tuple[NoiseParameter, float]] = ()) -> PassResult:
    every = list(params) + [p for p, _ in fixed]
    uu = np.concatenate([u, [v for _, v in fixed]])
    return ekf_pass(problem, *scales(problem.layout, len(problem.group_names), every, uu), record=True)


def _start(robot: Robot, measurements: Sequence[Measurement], motion: str, tendon_bias: bool,
           rejected: list[set[str]], kinds: set[str], warm: dict[str, float] | None = None,
           held: Sequence[str] = ()) -> _Run:
    """A fit's start: the problem, its parameters (``warm`` log-scales by name; ``held`` ones left
    at their hand-set values) and the EKF pass there."""
    layout = StateLayout(robot, motion, tendon_bias)
    problem = Problem.build(layout, measurements, rejected)
    ps, skipped = parameters(layout, problem, kinds)
    hold = [p for p in ps if p.name in held]
    ps = [p for p in ps if p.name not in held]
    u0 = np.array([(warm or {}).get(p.name, 0.0) for p in ps])
    first = _pass(problem, ps, u0)
    return _Run(problem, ps, skipped, u0, first, Linearization(problem, first), first, 1, hold)


def gate_rejections(robot: Robot, measurements: Sequence[Measurement], motion: str, tendon_bias: bool,
                    gate: float | None) -> list[set[str]]:
    """The readings the tracker's gate rejects, per message."""
    from .tracker import Tracker, TrackerParams
    if gate is None:
        return [set() for _ in measurements]
    tr = Tracker(robot, TrackerParams(motion=motion, tendon_bias=tendon_bias, gate=gate))
    return [set(tr.fuse(m, warn=False).rejected) for m in measurements]  # an older message: refused, not warned


def _with_scales(robot: Robot, run: _Run, motion: str) -> Robot:
    """``robot`` with the noise of ``run`` (for re-gating)."""
    results = [ParameterResult(p, float(np.exp(ui))) for p, ui in zip(run.params, run.u)]
    results += [ParameterResult(p, float(np.exp(ui))) for p, ui in run.fixed]
    tr = TuneResult(robot, motion, motion, False, results, 0.0, 0.0, {}, [], np.zeros(0), np.zeros(0),
                    np.zeros(0, dtype=np.int64), 0, 0, "", 0.0, False)
    return tr.tuned_robot()


def tune(robot: Robot, measurements: Sequence[Measurement], params: Sequence[str] = PARAMS,
         motion: str | None = None, tendon_bias: bool = False, gate: float | None = DEFAULT_GATE,
         method: str = "scoring", progress: Callable[[str], None] | None = None) -> TuneResult:
    """Estimate the noise parameters ``params`` of ``robot`` from ``measurements`` (see the module docstring).

    ``motion``: the hand-set motion model (default: the description's, else random walk);
    with ``"motion"`` in ``params`` both models are fitted and the likelier one is chosen.
    ``gate``: the tracker's gate, applied at the hand-set noise and again at the tuned noise
    (the readings it rejects are left out of every evaluation); ``method``: ``scoring``,
    ``lbfgs`` or ``em``.
    """
    t0 = time.perf_counter()
    kinds = set(params)
    bad = kinds - set(PARAMS)
    if bad:
        raise ValueError(f"unknown tune parameters {', '.join(sorted(bad))} (choose from {', '.join(PARAMS)})")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
    say = progress or (lambda _m: None)
    motion0 = motion or str(robot.description.get("motion", MOTIONS[0]))
    say(f"gating at the hand-set noise ({motion0}) ...")
    rejected = gate_rejections(robot, measurements, motion0, tendon_bias, gate)
    n_rejected_hand = sum(map(len, rejected))
    runs: dict[str, _Run] = {}

    def fit(mo: str, warm: _Run | None) -> None:
        old = runs.get(mo)
        if old is not None:
            start = dict(zip((p.name for p in old.params), old.u.tolist()))
        elif warm is not None:  # the other motion model: the sensors' scales carry over
            start = {p.name: float(v) for p, v in zip(warm.params, warm.u) if p.kind == "sensors"}
        else:
            start = {}
        held = [p.name for p in old.held] if old is not None else []
        runs[mo] = _start(robot, measurements, mo, tendon_bias, rejected, kinds, start, held)
        if old is not None:
            runs[mo].passes += old.passes
            runs[mo].evaluations += old.evaluations
        say(f"fitting {len(runs[mo].params)} scales under {mo} ...")
        _fit(runs[mo], method, say)

    def regate(mo: str) -> bool:
        nonlocal rejected
        if gate is None or not runs[mo].params:
            return False
        again = gate_rejections(_with_scales(robot, runs[mo], mo), measurements, mo, tendon_bias, gate)
        changed = sum(len(a ^ b) for a, b in zip(again, rejected))
        if changed <= max(REGATE_MIN, REGATE_FRACTION * int(runs[mo].problem.counts.sum())):
            return False
        say(f"gating again at the tuned noise: {sum(map(len, rejected))} -> {sum(map(len, again))} readings rejected")
        rejected = again
        return True

    fit(motion0, None)
    hand_set: dict[str, Any] = {"pass": runs[motion0].first, "rejected": rejected}
    if regate(motion0):
        fit(motion0, None)
    for mo in (m for m in MOTIONS if m != motion0 and "motion" in kinds):
        fit(mo, runs[motion0])
        if runs[mo].last.loglik > runs[motion0].last.loglik and regate(mo):
            for m2 in list(runs):
                fit(m2, None)
    finals: dict[str, list[ParameterResult]] = {}
    for mo in sorted(runs, key=lambda m: -runs[m].last.loglik):  # finalising can only lower a likelihood
        if finals and max(runs[m].last.loglik for m in finals) >= runs[mo].last.loglik:
            break
        finals[mo] = _finalise(runs[mo], method, say)
    best = max(finals, key=lambda m: (runs[m].last.loglik, m == motion0))
    run = runs[best]
    results = finals[best]
    order = {p.name: i for i, p in enumerate(parameters(run.problem.layout, run.problem, kinds)[0])}
    results.sort(key=lambda pr: order.get(pr.parameter.name, len(order)))
    for p in run.held:
        results.append(ParameterResult(p, 1.0, float("inf"), "not determined",
                                       "the recording barely informs it; held at the hand-set value"))
    for p, why in run.skipped:
        results.append(ParameterResult(p, 1.0, float("inf"), "no information", why + "; left unchanged"))
    hand = hand_set.get("pass")
    if hand is None or hand_set.get("rejected") is not rejected:
        hand = ekf_pass(runs[motion0].problem, np.ones(runs[motion0].problem.layout.size),
                        np.ones(len(run.problem.group_names)))
    fits = {mo: MotionFit(mo, hand.loglik if mo == motion0 else float("nan"), rn.last.loglik, rn.u, rn.passes,
                          rn.evaluations) for mo, rn in runs.items()}
    notes = [] if "motion" in kinds else ["the motion model was not tuned (add motion to --params to compare both)"]
    if n_rejected_hand != run.problem.rejected:
        notes.append(f"the gate rejected {n_rejected_hand} readings at the hand-set noise and "
                     f"{run.problem.rejected} at the tuned noise; both likelihoods are over the latter's readings")
    last = run.last
    from .weak import mean_state, weak_directions
    if last.means:
        for wd in weak_directions(robot, measurements, mean_state(last.means, robot.state_size)):
            notes.append(f"weakly observable: {wd.describe()} (pin it in the description: iscr-fusion tune --pin)")
    return TuneResult(robot, motion0, best, tendon_bias, results, hand.loglik, last.loglik, fits,
                      run.problem.group_names, hand.nis_per_dof(), last.nis_per_dof(), last.dof,
                      int(run.problem.counts.sum()), run.problem.rejected, method, time.perf_counter() - t0,
                      "motion" in kinds, notes)


def _finalise(run: _Run, method: str, say: Callable[[str], None]) -> list[ParameterResult]:
    """The uncertainty of every scale; the undetermined ones back at their hand-set values, the
    one-sided ones at their limits, and the others refitted with those held (repeated while the
    refit finds more)."""
    held: list[ParameterResult] = []
    for _ in range(MAX_OUTER):
        results = _uncertainty(run, say)
        hold = [i for i, pr in enumerate(results) if pr.status in ("not determined", "bounded")]
        if not hold:
            return results + held
        keep = [i for i in range(len(results)) if i not in hold]
        say(f"{run.problem.layout.motion}: refitting with {len(hold)} scale(s) held "
            "(not determined, or bounded from one side only) ...")
        held += [results[i] for i in hold]
        run.fixed += [(results[i].parameter, float(np.log(results[i].scale))) for i in hold]
        run.params = [run.params[i] for i in keep]
        run.u = run.u[keep]
        run.last = _pass(run.problem, run.params, run.u, run.fixed)
        run.passes += 1
        run.lin = Linearization(run.problem, run.last)
        _fit(run, method, say, coarse_start=False)
    return _uncertainty(run, say) + held


def _uncertainty(run: _Run, say: Callable[[str], None]) -> list[ParameterResult]:
    """Each parameter's scale and standard deviation (Fisher information at the optimum of the
    last linearisation), and what the recording says about it.  Where the standard deviation
    exceeds a tenth of ``UNDETERMINED_STD`` the likelihood itself is probed at a factor ``e``
    either way (the likelihood of a noise variance is often flat on one side): if neither side
    lowers it by ``LR_THRESHOLD`` the parameter is not determined (left at its hand-set value);
    if one side does not, the recording bounds it from one side only (kept, and reported)."""
    results = [ParameterResult(p) for p in run.params]
    if not run.params:
        return results
    say("parameter uncertainty from the Fisher information ...")
    obj = _Objective(run.lin, run.problem.layout, run.params, run.fixed)
    ll, _, info = run.lin.score(*obj.scales(run.u), *obj.masks)
    std = _std(info)
    lim = float(np.log(BOUND))
    for i, pr in enumerate(results):
        pr.std = float(std[i])
        pr.scale = float(np.exp(run.u[i]))
        flat_sides: list[float] = []
        if not np.isfinite(std[i]) or std[i] > 0.1 * UNDETERMINED_STD:
            for side in (-1.0, 1.0):
                v = run.u.copy()
                v[i] = np.clip(v[i] + side * UNDETERMINED_STD, -lim, lim)
                if v[i] == run.u[i] or ll - run.lin.loglik(*obj.scales(v)) < LR_THRESHOLD:
                    flat_sides.append(side)
        if len(flat_sides) == 2:
            pr.status, pr.scale = "not determined", 1.0
            pr.note = "the recording does not determine it (a factor e either way changes the likelihood too " \
                      "little); left unchanged"
        elif abs(run.u[i]) > lim - 1e-6:
            pr.status = "at bound"
            pr.note = f"the recording asks for {'more' if run.u[i] > 0 else 'less'} than x{BOUND:g}"
        elif flat_sides:
            up = flat_sides[0] < 0  # flat below: bounded from above
            run.u[i] = _one_sided_limit(run, obj, i, ll, 1.0 if up else -1.0, lim)
            pr.scale = float(np.exp(run.u[i]))
            pr.status = "bounded"
            pr.note = (f"the recording bounds it from {'above' if up else 'below'} only (the likelihood is flat "
                       f"{'below' if up else 'above'}); set at its one-sided limit")
    return results


def _one_sided_limit(run: _Run, obj: _Objective, i: int, ll: float, side: float, lim: float) -> float:
    """Where the likelihood, moving ``u_i`` towards the side the recording bounds, has fallen by
    ``ONE_SIDED_DROP`` (bisection on the linearisation): a value the recording does not reject, at
    the edge of its flat region (deep inside it the value is arbitrary, and a vanishing process
    noise makes the constant-velocity smoother's information matrix singular)."""
    lo, hi = float(run.u[i]), float(np.clip(run.u[i] + side * lim, -lim, lim))
    v = run.u.copy()
    v[i] = hi
    if ll - run.lin.loglik(*obj.scales(v)) < ONE_SIDED_DROP:
        return hi
    for _ in range(ONE_SIDED_STEPS):
        mid = 0.5 * (lo + hi)
        v[i] = mid
        if ll - run.lin.loglik(*obj.scales(v)) < ONE_SIDED_DROP:
            lo = mid
        else:
            hi = mid
    return lo


def _std(info: Array) -> Array:
    """Standard deviations from an information matrix; inf for a parameter it does not determine."""
    std = np.full(len(info), np.inf)
    ok = np.diag(info) > 0
    while ok.any():
        sub = info[np.ix_(ok, ok)]
        w = np.linalg.eigvalsh(sub)
        if w[0] > 1e-12 * w[-1]:
            std[ok] = np.sqrt(np.diag(np.linalg.inv(sub)))
            return std
        idx = np.flatnonzero(ok)
        ok[idx[np.argmin(np.diag(sub))]] = False  # drop the least informed and retry
    return std
