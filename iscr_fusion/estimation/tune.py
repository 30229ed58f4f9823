"""Noise parameters learnt from a recording: maximum innovation likelihood (``iscr-fusion tune``).

:func:`tune` ties the pieces of :mod:`iscr_fusion.estimation.tuning` together: the parameters
(:mod:`~iscr_fusion.estimation.tuning.parameters`: scales ``exp(u)`` on groups of the description's
sigmas, and the motion model: random walk or constant velocity, whichever has the higher maximised
likelihood, both having the same parameters), the objective and its optimisers
(:mod:`~iscr_fusion.estimation.tuning.objective`), their uncertainty
(:mod:`~iscr_fusion.estimation.tuning.uncertainty`) and the result
(:mod:`~iscr_fusion.estimation.tuning.result`, with the description edits of
:mod:`~iscr_fusion.estimation.tuning.edits`).

Method
------
The objective is the EKF's innovation log-likelihood (:mod:`iscr_fusion.estimation.likelihood`).
Readings that the EKF's gate rejects are left out of every evaluation (so that the objective is
smooth): those rejected at the hand-set noise, then those rejected at the tuned noise.  The EKF is
linearised along its own prior means; the optimiser runs on that linear model, starting on a few
windows of the recording; the EKF is then re-run at the optimum and re-linearised until the scales
move less than their tolerance.  The parameter uncertainty is the inverse Fisher information at
the optimum; parameters the recording does not determine go back to their hand-set values, those
it bounds from one side only to their one-sided limits, and the others are refitted with those
held.  Fisher scoring is the default; ``benchmarks/bench_tune.py --methods`` measures the three
optimisers side by side (``benchmarks/README.md``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..conventions import DEFAULT_GATE, MOTIONS, TUNE_METHODS, TUNE_PARAMS
from ..kinematics.robot import Robot
from .likelihood import Linearization, PassResult, Problem, ekf_pass
from .models import StateLayout
from .tuning.edits import edited, noise_edits
from .tuning.objective import Objective, maximise
from .tuning.parameters import NoiseParameter, Unseen, parameters, scales
from .tuning.result import Method, MotionFit, ParameterResult, Reason, Status, TuneResult
from .tuning.uncertainty import assess, tolerance
from .types import Measurement

__all__ = ["METHODS", "PARAMS", "MotionFit", "NoiseParameter", "ParameterResult", "Status", "TuneResult",
           "gate_rejections", "tune"]

PARAMS = TUNE_PARAMS
"""What ``tune`` may estimate (``--params``)."""
METHODS = TUNE_METHODS
"""The optimisers (:data:`~iscr_fusion.estimation.tuning.result.Method`)."""
MAX_OUTER = 5
"""Re-linearisations of the EKF per fit at most, and refits with more parameters held at most."""
REGATE_MIN = 10
"""Readings whose gate decision changes at the tuned noise before the fit is repeated: at least
this many ..."""
REGATE_FRACTION = 1e-3
"""... and this fraction of the readings."""
COARSE_STEPS = 600
"""Updates in all of the windows of the linearisation that give the optimiser its start."""
COARSE_WINDOWS = 6
"""Windows, evenly spread over the recording."""


@dataclass
class _Run:
    """One motion model's fit (updated as it proceeds).

    ``problem`` the recording's readings under that model, ``params`` the parameters optimised
    with log-scales ``u``, ``unseen`` those no reading depends on, ``first`` the EKF pass at the
    start, ``last`` the one at ``u`` and ``lin`` its linearisation; ``fixed`` the parameters held
    at a log-scale (not determined, or at their one-sided limit).
    """

    problem: Problem
    params: list[NoiseParameter]
    unseen: list[Unseen]
    u: Array
    last: PassResult
    lin: Linearization
    first: PassResult
    passes: int = 0
    fixed: list[tuple[NoiseParameter, float]] = field(default_factory=list)
    evaluations: int = 0


def _fit(run: _Run, method: Method, say: Callable[[str], None], coarse_start: bool = True) -> None:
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
            coarse = Objective(part, layout, run.params, run.fixed)
            u = maximise(coarse, u, method)
            run.evaluations += coarse.evaluations
        obj = Objective(run.lin, layout, run.params, run.fixed)
        un = maximise(obj, u, method)
        run.evaluations += obj.evaluations
        moved = float(np.max(np.abs(un - run.u)))
        if np.all(np.abs(un - run.u) < tolerance(obj)):
            break
        run.u = un
        run.last = _pass(run.problem, run.params, un, run.fixed)
        run.passes += 1
        run.lin = Linearization(run.problem, run.last)
        say(f"  {layout.motion}: EKF pass {run.passes}: log-likelihood {run.last.loglik:.1f} "
            f"(scales moved {moved:.2g})")


def _pass(problem: Problem, params: list[NoiseParameter], u: Array,
          fixed: Sequence[tuple[NoiseParameter, float]] = ()) -> PassResult:
    """The EKF pass at log-scales ``u`` (and the held ones), recorded for a linearisation."""
    every = list(params) + [p for p, _ in fixed]
    uu = np.concatenate([u, [v for _, v in fixed]])
    return ekf_pass(problem, *scales(problem.layout, len(problem.group_names), every, uu), record=True)


def _start(robot: Robot, measurements: Sequence[Measurement], motion: str, tendon_bias: bool,
           rejected: list[set[str]], kinds: set[str], warm: dict[str, float] | None = None) -> _Run:
    """A fit's start: the problem, its parameters (``warm`` log-scales by name, else 0) and the EKF
    pass there."""
    layout = StateLayout(robot, motion, tendon_bias)
    problem = Problem.build(layout, measurements, rejected)
    ps, unseen = parameters(layout, problem, kinds)
    u0 = np.array([(warm or {}).get(p.name, 0.0) for p in ps])
    first = _pass(problem, ps, u0)
    return _Run(problem, ps, unseen, u0, first, Linearization(problem, first), first, 1)


def gate_rejections(robot: Robot, measurements: Sequence[Measurement], motion: str, tendon_bias: bool,
                    gate: float | None) -> list[set[str]]:
    """The readings the tracker's gate rejects, per message (none without a gate)."""
    from .tracker import Tracker, TrackerParams
    if gate is None:
        return [set() for _ in measurements]
    tr = Tracker(robot, TrackerParams(motion=motion, tendon_bias=tendon_bias, gate=gate))
    return [set(tr.fuse(m, warn=False).rejected) for m in measurements]  # an older message: refused, not warned


def _scaled(run: _Run) -> list[tuple[NoiseParameter, float]]:
    """Every parameter of ``run`` with its scale (the optimised and the held ones)."""
    return [(p, float(np.exp(ui))) for p, ui in zip(run.params, run.u)] + [(p, float(np.exp(v))) for p, v in run.fixed]


def tune(robot: Robot, measurements: Sequence[Measurement], params: Sequence[str] = PARAMS,
         motion: str | None = None, tendon_bias: bool = False, gate: float | None = DEFAULT_GATE,
         method: Method = "scoring", progress: Callable[[str], None] | None = None) -> TuneResult:
    """Estimate the noise parameters ``params`` of ``robot`` from ``measurements`` (see the module docstring).

    Parameters
    ----------
    robot : Robot
        The hand-set description.
    measurements : sequence of Measurement
        The recording, in time order.
    params : sequence of str
        What to tune, among :data:`PARAMS` (``process``, ``sensors``, ``bias``, ``motion``); with
        ``motion`` both motion models are fitted and the likelier one is chosen.
    motion : str, optional
        The hand-set motion model (default: the description's, else random walk).
    tendon_bias : bool
        Estimate tendon biases (their ``bias_sigma`` is a parameter only then).
    gate : float or None
        The tracker's gate probability, applied at the hand-set noise and again at the tuned noise
        (the readings it rejects are left out of every evaluation); None: every reading.
    method : Method
        ``scoring`` (Fisher scoring), ``lbfgs`` or ``em``.
    progress : callable, optional
        Called with a line of progress at each stage.

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        For an unknown parameter kind or method.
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
    rejected_hand_set = rejected
    runs: dict[str, _Run] = {}

    def fit(mo: str, warm: _Run | None) -> None:
        old = runs.get(mo)
        if old is not None:
            start = dict(zip((p.name for p in old.params), old.u.tolist()))
        elif warm is not None:  # the other motion model: the sensors' scales carry over
            start = {p.name: float(v) for p, v in zip(warm.params, warm.u) if p.kind == "sensors"}
        else:
            start = {}
        runs[mo] = _start(robot, measurements, mo, tendon_bias, rejected, kinds, start)
        if old is not None:
            runs[mo].passes += old.passes
            runs[mo].evaluations += old.evaluations
        say(f"fitting {len(runs[mo].params)} scales under {mo} ...")
        _fit(runs[mo], method, say)

    def regate(mo: str) -> bool:
        nonlocal rejected
        if gate is None or not runs[mo].params:
            return False
        scaled = edited(robot, noise_edits(robot, _scaled(runs[mo]), mo))
        again = gate_rejections(scaled, measurements, mo, tendon_bias, gate)
        changed = sum(len(a ^ b) for a, b in zip(again, rejected))
        if changed <= max(REGATE_MIN, REGATE_FRACTION * int(runs[mo].problem.counts.sum())):
            return False
        say(f"gating again at the tuned noise: {sum(map(len, rejected))} -> {sum(map(len, again))} readings rejected")
        rejected = again
        return True

    fit(motion0, None)
    hand = runs[motion0].first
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
    results += [ParameterResult(s.parameter, 1.0, float("inf"),
                                Reason.NOT_ESTIMATED if s.missing is None else Reason.NO_READINGS, s.missing or "")
                for s in run.unseen]
    if rejected_hand_set is not rejected:  # the hand-set likelihood over the tuned run's readings
        hand = ekf_pass(runs[motion0].problem, np.ones(runs[motion0].problem.layout.size),
                        np.ones(len(run.problem.group_names)))
    fits = {mo: MotionFit(mo, hand.loglik if mo == motion0 else float("nan"), rn.last.loglik, rn.u, rn.passes,
                          rn.evaluations) for mo, rn in runs.items()}
    last = run.last
    from .weak import mean_state, weak_directions
    weak = weak_directions(robot, measurements, mean_state(last.means, robot.state_size)) if last.means else []
    edits = noise_edits(robot, [(pr.parameter, pr.scale) for pr in results if pr.status.changed], best)
    return TuneResult(robot=robot, tuned_robot=edited(robot, edits), edits=edits, motion_before=motion0, motion=best,
                      motion_tuned="motion" in kinds, tendon_bias=tendon_bias, method=method, params=results,
                      fits=fits, loglik_before=hand.loglik, loglik_after=last.loglik,
                      group_names=run.problem.group_names, nis_before=hand.nis_per_dof(),
                      nis_after=last.nis_per_dof(), dof=last.dof, readings=int(run.problem.counts.sum()),
                      rejected=run.problem.rejected, rejected_hand_set=sum(map(len, rejected_hand_set)), weak=weak,
                      elapsed_s=time.perf_counter() - t0)


def _finalise(run: _Run, method: Method, say: Callable[[str], None]) -> list[ParameterResult]:
    """The uncertainty of every scale (:func:`~iscr_fusion.estimation.tuning.uncertainty.assess`);
    the undetermined ones back at their hand-set values, the one-sided ones at their limits, and
    the others refitted with those held (repeated while the refit finds more, ``MAX_OUTER`` times
    at most)."""
    held: list[ParameterResult] = []
    for _ in range(MAX_OUTER):
        results = _assess(run, say)
        hold = [i for i, pr in enumerate(results) if pr.status in (Status.NOT_DETERMINED, Status.BOUNDED)]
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
    return _assess(run, say) + held


def _assess(run: _Run, say: Callable[[str], None]) -> list[ParameterResult]:
    """Each optimised parameter's result at the last linearisation (``run.u`` takes the one-sided limits)."""
    if not run.params:
        return []
    say("parameter uncertainty from the Fisher information ...")
    results, run.u = assess(Objective(run.lin, run.problem.layout, run.params, run.fixed), run.u)
    return results
