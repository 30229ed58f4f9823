"""Glue between ``tune`` and the estimator commands: the tuned description as a YAML edit, and
``track --tune`` / ``smooth --tune`` (tune on the same recording, then estimate)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..conventions import MOTIONS
from ..conventions import TUNE_PARAMS as PARAMS

if TYPE_CHECKING:  # the command modules import this one at --help: nothing heavy at import
    from ..estimation.tune import TuneResult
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


ELEMENT_KEYS = ("modes", "prior_sigma", "process_sigma", "encoder_sigma", "axial_strain_process_sigma")
SENSOR_KEYS = ("sigma", "bias_sigma")


def description_edits(before: dict[str, Any], after: dict[str, Any]) -> list[tuple[tuple[str, str], Any]]:
    """The values ``tune`` (and ``--pin``) may change that differ between two validated descriptions."""
    out: list[tuple[tuple[str, str], Any]] = []
    if before.get("motion") != after.get("motion"):
        out.append((("", "motion"), after["motion"]))
    for e0, e1 in zip(before["chain"], after["chain"]):
        for key in ELEMENT_KEYS:
            if key in e1 and e0.get(key) != e1[key]:
                out.append(((e1["name"], key), e1[key]))
        for kind in ("strings", "tendons"):
            for p0, p1 in zip(e0.get(kind, []), e1.get(kind, [])):
                for key in SENSOR_KEYS:
                    if key in p1 and p0.get(key) != p1[key]:
                        out.append(((p1["name"], key), p1[key]))
    return out


def yaml_edit(result: TuneResult, final: dict[str, Any] | None = None) -> Any:
    """The edit of the description document that writes the tuned values (``final``: the whole
    tuned description, e.g. pinned too; default the result's)."""
    from ..io.descriptions import element, flow_list, number, sensor
    edits = description_edits(result.robot.description, final if final is not None else result.description())

    def edit(doc: Any) -> None:
        for (name, key), value in edits:
            if name == "":
                doc[key] = value
            elif key in ("sigma", "bias_sigma"):
                sensor(doc, name)[key] = number(value)
            elif key == "modes":
                seq = flow_list([int(v) for v in value])
                element(doc, name)[key] = seq
            elif isinstance(value, list):
                element(doc, name)[key] = flow_list(value)
            else:
                element(doc, name)[key] = number(value)
    return edit


def header(result: TuneResult, bag: Path) -> str:
    """The comment block a tuned description starts with."""
    changed = ", ".join(p.parameter.name for p in result.tuned) or "nothing"
    return (f"tuned by iscr-fusion tune on {bag.name} ({result.readings} readings): motion {result.motion}, "
            f"innovation log-likelihood {result.loglik_before:.1f} -> {result.loglik_after:.1f}\n"
            f"tuned: {changed}")


def to_json(result: TuneResult) -> str:
    """The result as JSON (values in the description's units)."""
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
                        "scale": pr.scale, "relative_std": num(pr.std), "status": pr.status, "note": pr.note}
                       for pr in result.params],
        "nis_per_dof": {g: {"before": num(b), "after": num(a), "readings": int(d)}
                        for g, b, a, d in zip(result.group_names, result.nis_before, result.nis_after, result.dof)},
        "notes": result.notes}, indent=2)


def run_tune(robot: Robot, rec: Recording, params: list[str], motion: str | None, tendon_bias: bool,
             gate: float | None, method: str = "scoring", quiet: bool = False) -> TuneResult:
    """Tune on ``rec`` with progress lines on stderr."""
    from ..estimation.tune import tune
    say = (lambda m: None) if quiet else (lambda m: print(f"  tune: {m}", file=sys.stderr, flush=True))
    return tune(robot, rec.measurements, params=params, motion=motion, tendon_bias=tendon_bias, gate=gate,
                method=method, progress=say)


def tuned_for_estimator(args: argparse.Namespace, robot: Robot, rec: Recording, gate: float | None
                        ) -> tuple[Robot, str, dict[str, object]]:
    """``--tune`` of ``track``/``smooth``: the tuned robot, its motion model and the summary entry
    ``noise`` (which parameters the estimate used)."""
    params = list(args.tune_params)
    if args.motion is not None and "motion" in params:
        params.remove("motion")  # an explicit --motion is kept
    res = run_tune(robot, rec, params, args.motion, args.tendon_bias, gate, quiet=args.quiet)
    lines = [f"tuned on this recording ({res.elapsed_s:.1f} s, innovation log-likelihood "
             f"{res.loglik_before:.1f} -> {res.loglik_after:.1f}), motion {res.motion}"]
    for pr in res.params:
        if pr.status in ("tuned", "at bound"):
            lines.append(f"    {pr.parameter.name}: {_fmt(pr.before)} -> {_fmt(pr.after)} {pr.parameter.unit}")
    kept = [pr.parameter.name for pr in res.params if pr.status not in ("tuned", "at bound")]
    if kept:
        lines.append("    hand-set (not determined by this recording): " + ", ".join(kept))
    return res.tuned_robot(), res.motion, {"noise": "\n".join(lines)}


def motion_of(args: argparse.Namespace, robot: Robot) -> str:
    """``--motion``, else the description's ``motion``, else random walk."""
    given = getattr(args, "motion", None)
    return str(given or robot.description.get("motion", MOTIONS[0]))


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
