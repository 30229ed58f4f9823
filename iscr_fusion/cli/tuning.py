"""``tune`` on the command line: its flags, its words (the summary, the JSON output, the notes and
the header of a tuned description), and ``track --tune`` / ``smooth --tune`` (tune on the same
recording, then estimate)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..conventions import TUNE_PARAMS as PARAMS
from .options import MOTION_CHOICES, ModelOptions, Motion, one_of

if TYPE_CHECKING:  # the command modules import this one at --help: nothing heavy at import
    from ..estimation.tuning.result import Method, ParameterResult, TuneResult
    from ..estimation.types import Measurement
    from ..io.bags import Recording
    from ..kinematics.robot import Robot


def parse_params(text: str) -> list[str]:
    """``--params process,sensors,bias,motion`` (an argparse type)."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in PARAMS]
    if bad or not items:
        raise argparse.ArgumentTypeError(f"choose from {','.join(PARAMS)} (comma-separated), got {text!r}")
    return items


def add_tune_flag(p: argparse.ArgumentParser) -> None:
    """``--tune`` and ``--tune-params`` of the estimator commands."""
    p.add_argument("--tune", action="store_true",
                   help="first tune the noise of the description on this recording (iscr-fusion tune), "
                        "then estimate with it")
    p.add_argument("--tune-params", type=parse_params, default=list(PARAMS), metavar="LIST",
                   help=f"with --tune: what to tune (default {','.join(PARAMS)})")


def notes(result: TuneResult) -> list[str]:
    """The notes of a tuning: the motion model not tuned, a gate that rejected other readings at
    the tuned noise, the weakly observable directions (and the flag that pins them)."""
    out = [] if result.motion_tuned else ["the motion model was not tuned (add motion to --params to compare both)"]
    if result.rejected_hand_set != result.rejected:
        out.append(f"the gate rejected {result.rejected_hand_set} readings at the hand-set noise and "
                   f"{result.rejected} at the tuned noise; both likelihoods are over the latter's readings")
    out += [f"weakly observable: {wd.describe()} (pin it in the description: iscr-fusion tune --pin)"
            for wd in result.weak]
    return out


def parameter_note(pr: ParameterResult) -> str:
    """Why a parameter has its status, in words (empty for a tuned one)."""
    from ..estimation.tuning.parameters import BOUND
    from ..estimation.tuning.result import Reason
    words = {
        Reason.FIT: "",
        Reason.ABOVE_BOUND: f"the recording asks for more than x{BOUND:g}",
        Reason.BELOW_BOUND: f"the recording asks for less than x{BOUND:g}",
        Reason.BOUNDED_ABOVE: "the recording bounds it from above only (the likelihood is flat below); "
                              "set at its one-sided limit",
        Reason.BOUNDED_BELOW: "the recording bounds it from below only (the likelihood is flat above); "
                              "set at its one-sided limit",
        Reason.FLAT: "the recording does not determine it (a factor e either way changes the likelihood too "
                     "little); left unchanged",
        Reason.NO_READINGS: f"no {pr.missing}; left unchanged",
        Reason.NOT_ESTIMATED: "biases are not estimated (no tendon_bias / --tendon-bias); left unchanged",
    }
    return words[pr.reason]


def format_result(result: TuneResult, extra_notes: Sequence[str] = ()) -> str:
    """The terminal summary: likelihoods per motion model, parameters before and after with their
    uncertainty and status, NIS per sensor group against its 95% band, notes (then ``extra_notes``)."""
    import numpy as np
    from scipy.stats import chi2
    lines = [f"tune: {result.readings} readings ({result.rejected} rejected by the gate), "
             f"method {result.method}, {result.elapsed_s:.1f} s"]
    for m, f in result.fits.items():
        hand = f"{f.loglik_before:.1f} (hand-set) -> " if np.isfinite(f.loglik_before) else ""
        lines.append(f"  motion {m}: log-likelihood {hand}{f.loglik:.1f} tuned "
                     f"({f.passes} EKF passes, {f.evaluations} linearised evaluations)")
    chosen = "chosen by likelihood" if result.motion_tuned else "as given"
    lines.append(f"  motion model: {result.motion} ({chosen}); log-likelihood {result.loglik_before:.1f} -> "
                 f"{result.loglik_after:.1f} (+{result.loglik_after - result.loglik_before:.1f})")
    lines.append(f"  {'parameter':34s} {'hand-set':>12s} {'tuned':>12s} {'scale':>8s} {'+-1 sd':>8s}  status")
    for pr in result.params:
        p = pr.parameter
        sd = f"{100 * pr.std:.1f}%" if np.isfinite(pr.std) else "-"
        note = parameter_note(pr)
        lines.append(f"  {p.name:34s} {_sigmas(p.sigmas):>12s} {_sigmas(pr.after):>12s} {pr.scale:8.3g} {sd:>8s}  "
                     f"{pr.status.value}{': ' + note if note else ''}")
    lines.append(f"  NIS per dof by sensor group (hand-set {result.motion_before} -> tuned {result.motion}):")
    for g, nm in enumerate(result.group_names):
        if result.dof[g] == 0:
            lines.append(f"    {nm:20s} no readings")
            continue
        lo, hi = (float(v) for v in np.asarray(chi2.ppf([0.025, 0.975], result.dof[g])) / result.dof[g])
        ok = "inside" if lo <= result.nis_after[g] <= hi else "outside"
        lines.append(f"    {nm:20s} {result.nis_before[g]:8.3f} -> {result.nis_after[g]:8.3f}  "
                     f"(95% band {lo:.3f}..{hi:.3f}, {ok}; {result.dof[g]} readings)")
    lines += [f"  note: {n}" for n in [*notes(result), *extra_notes]]
    return "\n".join(lines)


def _sigmas(v: Any) -> str:
    """Sigmas of a parameter: one value when equal, else their range."""
    import numpy as np
    v = np.atleast_1d(v)
    if np.allclose(v, v[0], rtol=1e-9):
        return f"{v[0]:.4g}"
    return f"{v.min():.3g}..{v.max():.3g}"


def header(result: TuneResult, bag: Path) -> str:
    """The comment block a tuned description starts with."""
    changed = ", ".join(p.parameter.name for p in result.params if p.status.changed) or "nothing"
    return (f"tuned by iscr-fusion tune on {bag.name} ({result.readings} readings): motion {result.motion}, "
            f"innovation log-likelihood {result.loglik_before:.1f} -> {result.loglik_after:.1f}\n"
            f"tuned: {changed}")


def to_json(result: TuneResult, extra_notes: Sequence[str] = ()) -> str:
    """The result as JSON (values in the description's units; ``status`` the :class:`Status` value)."""
    import numpy as np
    def num(v: float) -> float | None:
        return float(v) if np.isfinite(v) else None
    return json.dumps({
        "motion_before": result.motion_before, "motion": result.motion,
        "loglik_before": num(result.loglik_before), "loglik_after": num(result.loglik_after),
        "loglik_by_motion": {m: num(f.loglik) for m, f in result.fits.items()},
        "readings": result.readings, "rejected": result.rejected, "method": result.method,
        "elapsed_s": result.elapsed_s,
        "parameters": [{"name": pr.parameter.name, "kind": pr.parameter.kind, "unit": pr.parameter.unit,
                        "before": [num(v) for v in pr.before], "after": [num(v) for v in pr.after],
                        "scale": pr.scale, "relative_std": num(pr.std), "status": pr.status.value,
                        "note": parameter_note(pr)}
                       for pr in result.params],
        "nis_per_dof": {g: {"before": num(b), "after": num(a), "readings": int(d)}
                        for g, b, a, d in zip(result.group_names, result.nis_before, result.nis_after, result.dof)},
        "notes": [*notes(result), *extra_notes]}, indent=2)


@dataclass(frozen=True)
class TuneSettings:
    """What a tuning runs with: the parameters to tune (:data:`~iscr_fusion.conventions.TUNE_PARAMS`),
    the hand-set motion model (None: the description's; ``motion`` among the parameters: chosen
    by likelihood), tendon biases, the gate probability (None: no gating) and the optimiser."""

    params: Sequence[str]
    motion: Motion | None
    tendon_bias: bool
    gate: float | None
    method: Method = "scoring"


def run_tune(robot: Robot, rec: Recording, settings: TuneSettings, quiet: bool = False) -> TuneResult:
    """Tune on ``rec`` with progress lines on stderr (none when ``quiet``)."""
    from ..estimation.tune import tune
    say = (lambda m: None) if quiet else (lambda m: print(f"  tune: {m}", file=sys.stderr, flush=True))
    s = settings
    return tune(robot, rec.measurements, params=list(s.params), motion=s.motion, tendon_bias=s.tendon_bias,
                gate=s.gate, method=s.method, progress=say)


@dataclass(frozen=True)
class Tuned:
    """What ``--tune`` gives the estimator: the tuned robot, its motion model and the summary
    entry ``noise`` (which parameters the estimate used)."""

    robot: Robot
    motion: Motion
    info: dict[str, object]


def tuned_for_estimator(model: ModelOptions, robot: Robot, rec: Recording, gate: float | None, quiet: bool) -> Tuned:
    """``--tune`` of ``track``/``smooth``: tune on the recording (an explicit ``--motion`` is kept)."""
    from ..estimation.tuning.result import Status
    params = [p for p in model.tune_params if not (model.motion is not None and p == "motion")]
    res = run_tune(robot, rec, TuneSettings(params, model.motion, model.tendon_bias, gate), quiet=quiet)
    lines = [f"tuned on this recording ({res.elapsed_s:.1f} s, innovation log-likelihood "
             f"{res.loglik_before:.1f} -> {res.loglik_after:.1f}), motion {res.motion}"]
    for pr in res.params:
        if pr.status in (Status.TUNED, Status.AT_BOUND):
            lines.append(f"    {pr.parameter.name}: {_fmt(pr.before)} -> {_fmt(pr.after)} {pr.parameter.unit}")
    kept = [pr.parameter.name for pr in res.params if pr.status not in (Status.TUNED, Status.AT_BOUND)]
    if kept:
        lines.append("    hand-set (not determined by this recording): " + ", ".join(kept))
    return Tuned(res.tuned_robot, one_of(res.motion, MOTION_CHOICES, "the tuned motion"), {"noise": "\n".join(lines)})


def motion_of(given: Motion | None, robot: Robot) -> Motion:
    """``--motion`` (``given``), else the description's ``motion``, else random walk."""
    if given is not None:
        return given
    return one_of(robot.description.get("motion", MOTION_CHOICES[0]), MOTION_CHOICES, f"{robot.name}: motion")


def _fmt(v: Any) -> str:
    import numpy as np
    a = np.atleast_1d(np.asarray(v, dtype=float))
    return f"{a[0]:.4g}" if np.allclose(a, a[0]) else f"{a.min():.4g}..{a.max():.4g}"


def weak_info(robot: Robot, measurements: Any, res: Any) -> dict[str, object]:
    """The summary entry ``weakly observable`` of an estimator run (empty when there is none)."""
    from ..estimation.weak import mean_state
    if not res.means:
        return {}
    return _weak_entry(robot, {n for m in measurements for n in m.readings}, mean_state(res.means, robot.state_size))


def _weak_entry(robot: Robot, reporting: set[str], x: Any) -> dict[str, object]:
    from ..estimation.weak import weak_directions
    dirs = weak_directions(robot, reporting=reporting, x=x)
    return {"weakly observable": "; ".join(d.describe() for d in dirs)} if dirs else {}


class WeakWatch:
    """What :func:`weak_info` needs, gathered from a streamed run without holding it: the names
    that report (wrap the measurements) and the running mean of the robot states (wrap the
    estimates, anything with ``mean``)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.reporting: set[str] = set()
        self.total: Any = None
        self.count = 0

    def measurements(self, items: Iterable[Measurement]) -> Iterator[Measurement]:
        for m in items:
            self.reporting.update(m.readings)
            yield m

    def estimates(self, items: Iterable[Any]) -> Iterator[Any]:
        n = self.robot.state_size
        for e in items:
            q = e.mean[:n]
            self.total = q.copy() if self.total is None else self.total + q
            self.count += 1
            yield e

    def info(self) -> dict[str, object]:
        """The summary entry (empty when there is none, or no estimate)."""
        if not self.count:
            return {}
        return _weak_entry(self.robot, self.reporting, self.total / self.count)
