"""``iscr-fusion design``: string routings that minimise the expected posterior tip uncertainty."""

from __future__ import annotations

import argparse
import json
import os
import uuid
from pathlib import Path
from typing import Any

from ...conventions import MAX_PATHS
from ...errors import IscrFusionError, OutputError
from .. import arguments
from ..options import positive

DEFAULT_SHAPES = 24
"""Workspace shapes (random bent shapes, or samples of the scenario) besides the straight robot."""
DEFAULT_BEND_DEG = 60.0
"""Typical bend of the random workspace shapes [deg] (as ``analyze``)."""


MAX_SHAPES = 10_000
"""Largest ``--shapes`` (each costs one information matrix per optimiser evaluation)."""
MAX_KNOTS = 64
"""Largest ``--knots`` of a table routing."""
MAX_STARTS = 1_000
"""Largest ``--starts`` per segment."""


def register(sub: Any) -> None:
    p = sub.add_parser("design", help="optimise the string routings to minimise the predicted tip uncertainty",
                       description="Per segment, optimises the routing of its strings (phase, radius, helical "
                                   "turns, end point, or a tabulated path) to minimise the expected posterior "
                                   "tip-position uncertainty (all sensors and the prior) over workspace shapes, "
                                   "within manufacturability bounds (the segment's design block or the flags). "
                                   "Writes the designed description (every other line as in the input), prints a "
                                   "before/after table and writes a PNG of the tip std over the workspace.")
    arguments.robot(p, required=False)
    p.add_argument("--out", required=True, type=Path, metavar="R_designed.yaml", help="the designed description")
    p.add_argument("--strings", type=positive(int, MAX_PATHS), default=None, metavar="N",
                   help="strings per segment after the design (default: as many as now); the first N keep "
                        "their names, new ones are <segment>/s<k> with k counting on from the present number")
    g = p.add_argument_group("workspace")
    g.add_argument("--workspace", default=None, metavar="SCENARIO",
                   help="sample the workspace from a scenario's motion (a scenario file or a shipped name: "
                        "unloaded_motion, tip_load, contact_pushes) through the Cosserat rod; default: random "
                        "bent shapes")
    g.add_argument("--shapes", type=positive(int, MAX_SHAPES), default=DEFAULT_SHAPES, metavar="K",
                   help=f"workspace shapes besides the straight robot (default {DEFAULT_SHAPES}): random bent "
                        "shapes, or samples evenly spaced over the scenario")
    g.add_argument("--bend-deg", type=positive(float, 360.0), default=DEFAULT_BEND_DEG, metavar="DEG",
                   help=f"typical bend of the random shapes (default {DEFAULT_BEND_DEG:g})")
    g = p.add_argument_group("optimiser")
    g.add_argument("--criterion", choices=["A", "D", "tip"], default="tip",
                   help="tip: expected tip-position variance (default); A: mean coefficient variance; "
                        "D: log det of the coefficient covariance")
    g.add_argument("--routing", choices=["helical", "table"], default="helical",
                   help="routing family: helical (phase, radius, turns, end; parallel when turns vanish) or "
                        "table (phase and radius at --knots points, and the end)")
    g.add_argument("--knots", type=positive(int, MAX_KNOTS), default=7, metavar="K",
                   help="knots of a table routing (default 7)")
    g.add_argument("--starts", type=positive(int, MAX_STARTS), default=8, metavar="M",
                   help="optimiser starts per segment: the input design and M-1 random ones (default 8)")
    g.add_argument("--seed", type=int, default=0, help="seed of the random starts and shapes (default 0)")
    g.add_argument("--axial-strain", type=float, nargs="+", default=None, metavar="EPS",
                   help="unmodelled axial strain (magnitude, e.g. 2.5e-4) of every segment, or one per segment in "
                        "chain order, whose tip bias the tip and A criteria add; default: with --workspace the "
                        "rod's own strain at each sample, else 0")
    g.add_argument("--string-sigma", type=positive(), default=None, metavar="M",
                   help="reading noise std [m] of new strings (default: the segment's first string's)")
    g = p.add_argument_group("manufacturability bounds (override every segment's design block)")
    g.add_argument("--radius", type=positive(), nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="string radius range [m] (default: the range of the segment's present strings)")
    g.add_argument("--min-spacing-deg", type=float, default=None, metavar="DEG",
                   help="minimum angle between any two strings at every arc length (default 15)")
    g.add_argument("--max-turns", type=float, default=None, metavar="T",
                   help="largest |helical turns| over a segment (default 1; 0: parallel strings only)")
    g.add_argument("--min-end", type=positive(), default=None, metavar="M",
                   help="shortest string end point [m] (default a quarter of the segment length)")
    g = p.add_argument_group("output")
    g.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="tip std over the workspace before and after (default: beside --out, <out>_tip_std.png)")
    g.add_argument("--force", action="store_true", help="replace existing outputs")
    g.add_argument("--json", action="store_true", help="print the report as JSON")
    g.add_argument("--quiet", action="store_true", help="no progress bar or report")
    p.set_defaults(func=run)


def _plot_path(args: argparse.Namespace) -> Path:
    if args.plot is not None:
        return Path(args.plot)
    out = Path(args.out)
    return out.with_name(f"{out.stem}_tip_std.png")


def _command_line(args: argparse.Namespace, robot_path: Path) -> str:
    strain = " ".join(f"{e:g}" for e in args.axial_strain) if args.axial_strain else None
    parts = ["iscr-fusion design", f"--robot {robot_path}", f"--out {args.out}"]
    for flag, value in (("--strings", args.strings), ("--workspace", args.workspace), ("--shapes", args.shapes),
                        ("--criterion", args.criterion), ("--routing", args.routing), ("--starts", args.starts),
                        ("--seed", args.seed), ("--axial-strain", strain), ("--string-sigma", args.string_sigma),
                        ("--min-spacing-deg", args.min_spacing_deg), ("--max-turns", args.max_turns),
                        ("--min-end", args.min_end)):
        if value is not None:
            parts.append(f"{flag} {value}")
    if args.workspace is None:
        parts.append(f"--bend-deg {args.bend_deg:g}")
    if args.routing == "table":
        parts.append(f"--knots {args.knots}")
    if args.radius is not None:
        parts.append(f"--radius {args.radius[0]:g} {args.radius[1]:g}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from ...evaluation import design as dz
    from ...evaluation.observability import analyze_robot, bent_samples
    from ...io.descriptions import check_output, load_round_trip, plain, write_edited
    from ...io.routing_edit import set_strings
    from ...kinematics.robot import Robot
    from ...resources import scenario_file
    from ..progress import Progress

    t_all = time.perf_counter()
    robot_path = arguments.robot_path(args.robot)
    out, plot = Path(args.out), _plot_path(args)
    check_output(robot_path, out, args.force)
    if plot.suffix.lower() != ".png":
        raise OutputError(f"{plot}: the plot must be a .png file")
    if plot.resolve() == out.resolve():
        raise OutputError(f"{plot}: the plot would replace the designed description")
    check_output(robot_path, plot, args.force)
    if args.max_turns is not None and args.max_turns < 0:
        raise dz.DesignError(f"--max-turns must be >= 0, got {args.max_turns:g}")
    robot = Robot.from_yaml(robot_path)
    _, doc = load_round_trip(robot_path)  # read as every command reads it, before any work
    overrides = {"radius": list(args.radius) if args.radius is not None else None,
                 "min_spacing_deg": args.min_spacing_deg, "max_turns": args.max_turns, "min_end": args.min_end}
    segs = [s for s in robot.segments if len(s.strings) or args.strings]
    constraints = {s.name: dz.segment_constraints(robot, s, overrides) for s in segs}
    for s in segs:  # bounds that no routing satisfies: before any work
        constraints[s.name].check(args.strings or len(s.strings), s.length, s.name)

    # the workspace: the straight robot and K shapes
    strain: dict[str, Any] = {}
    if args.workspace is not None:
        from ...simulation.scenario import Scenario
        from ...simulation.workspace import scenario_workspace
        given = Path(args.workspace)
        path = given if given.suffix in (".yaml", ".yml") or given.exists() else scenario_file(args.workspace)
        if not path.exists():
            raise IscrFusionError(f"{args.workspace}: no such scenario file or shipped scenario")
        scenario = Scenario.from_yaml(path)
        ws = scenario_workspace(robot, scenario, args.shapes)
        shapes = ws.states
        strain = {name: np.concatenate([[0.0], e]) for name, e in ws.axial_strain.items()}  # straight: no load
        workspace = f"scenario {scenario.name}, {len(shapes)} samples"
    else:
        shapes = bent_samples(robot, args.shapes, args.bend_deg, np.random.default_rng(args.seed))
        workspace = f"{len(shapes)} random shapes of about {args.bend_deg:g} deg"
    if args.axial_strain is not None:
        eps = list(args.axial_strain)
        if len(eps) not in (1, len(robot.segments)) or not np.all(np.isfinite(eps)):
            raise dz.DesignError(f"--axial-strain needs one finite value or one per segment ({len(robot.segments)}), "
                                 f"got {' '.join(f'{e:g}' for e in eps)}")
        strain = {s.name: abs(eps[i if len(eps) > 1 else 0]) for i, s in enumerate(robot.segments)}
    states = [robot.zero_state()] + shapes

    with Progress("design", quiet=args.quiet or args.json, unit="start") as bar:
        result = dz.design_robot(robot, states, args.criterion, args.strings, constraints, args.starts, args.seed,
                                 args.routing, args.knots, args.string_sigma, bar.callback, strain)

    def edit(doc: Any) -> None:
        for sd in result.segments:
            set_strings(doc, sd.name, [dict(name=s.name, sigma=s.sigma, **s.fields(sd.length)) for s in sd.after])

    edit(doc)
    designed = Robot.from_dict(plain(doc))
    before = analyze_robot(robot, states=shapes, workspace=workspace)
    after = analyze_robot(designed, states=shapes, workspace=workspace)
    rows = dz.comparison((robot, designed), (before, after))
    key = dz.REPORT_SET
    r0, r1 = rows["robot"]["before"]["tip_std_mm"][key], rows["robot"]["after"]["tip_std_mm"][key]
    cmd = _command_line(args, robot_path)
    header = (f"Strings routed by `{cmd}`\n"
              f"(criterion {args.criterion}, workspace: the straight robot and {workspace}). Predicted robot tip std "
              f"[mm], {key},\nstraight / bent median / bent max: before {_triple(r0)}, after {_triple(r1)}.\n")
    write_edited(robot_path, out, edit, force=args.force, header=header)

    from ...viz.plots import design_plot
    tips = np.array([robot.tip(x)[:3, 3] for x in shapes])
    std0 = np.array(before.robot_tip_std_mm_samples[key])
    std1 = np.array(after.robot_tip_std_mm_samples[key])
    tmp = plot.with_name(f".{plot.stem}.partial-{uuid.uuid4().hex[:8]}.png")
    try:
        design_plot(tips, std0, std1, tmp, f"{robot.name}: predicted tip std ({key}) before and after the "
                    f"routing design\nworkspace: {workspace}; {len(robot.string_names)} -> "
                    f"{len(designed.string_names)} strings",
                    straight=(float(before.robot_tip_std_mm[key]), float(after.robot_tip_std_mm[key])))
        os.replace(tmp, plot)
    except OSError as exc:
        raise OutputError(f"{plot}: cannot write ({exc.strerror or exc})") from None
    finally:
        tmp.unlink(missing_ok=True)
    elapsed = time.perf_counter() - t_all

    if args.json:
        print(json.dumps({"robot": robot.name, "input": str(robot_path), "out": str(out), "plot": str(plot),
                          "criterion": args.criterion, "routing": args.routing, "seed": args.seed,
                          "workspace": workspace, "shapes": len(states), "starts": args.starts,
                          "optimiser_s": result.elapsed_s, "elapsed_s": elapsed, "command": cmd,
                          "segments": [s.to_dict() for s in result.segments], "table": rows}, indent=2))
    elif not args.quiet:
        print(_report(result, rows, workspace, len(states), elapsed, out, plot))
    return 0


def _triple(t: dict[str, float | None]) -> str:
    return " / ".join("unobs." if t[k] is None else f"{t[k]:.2f}" for k in ("straight", "bent_median", "bent_max"))


def _report(result: Any, rows: dict[str, Any], workspace: str, n_states: int, elapsed: float, out: Path,
            plot: Path) -> str:
    from ...evaluation.design import FIGURE_UNITS, format_comparison
    lines = [f"Routing design of robot {result.robot!r}: criterion {result.criterion}, {result.family} routing, "
             f"workspace: the straight robot and {workspace} ({n_states} shapes), seed {result.seed}; "
             f"optimised in {result.elapsed_s:.1f} s",
             ""]
    for sd in result.segments:
        c = sd.constraints
        lines.append(f"segment {sd.name}: radius {c.radius[0] * 1e3:g}..{c.radius[1] * 1e3:g} mm, spacing >= "
                     f"{c.min_spacing_deg:g} deg, |turns| <= {c.max_turns:g}, end >= {c.min_end:g} m; "
                     f"{sd.feasible_starts}/{sd.starts} starts feasible")
        strain = f" with an axial strain of {sd.axial_strain_rms:.3g} (RMS)" if sd.axial_strain_rms else ""
        lines.append(f"  criterion{strain} [{FIGURE_UNITS[result.criterion]}]: {sd.figure_before:.4g} -> "
                     f"{sd.figure_after:.4g}")
        if sd.violations_before:
            lines.append(f"  note: the input routing breaks these bounds ({len(sd.violations_before)}): "
                         + "; ".join(sd.violations_before[:3]) + ("; ..." if len(sd.violations_before) > 3 else ""))
        for s in sd.after:
            lines.append("    " + s.describe(sd.length))
    lines += ["", format_comparison(rows), "",
              "rank and condition: strings alone at the straight shape; tip std: segment tips in their own base "
              "frame, robot tip in the base frame", f"wrote {out} and {plot} ({elapsed:.1f} s in all)"]
    return "\n".join(lines)
