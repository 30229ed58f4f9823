"""``iscr-fusion design``: string routings that minimise the expected posterior tip uncertainty."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import MAX_PATHS
from ...errors import IscrFusionError, OutputError
from ...parallel import IN_PROCESS, Engine
from .. import arguments
from ..batch import cluster_argument, engine_of
from ..options import count, positive

if TYPE_CHECKING:
    from ..._typing import Array
    from ...kinematics.robot import Robot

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
    p.add_argument("--jobs", type=count(1, 1024), default=1, metavar="N",
                   help="run the optimiser starts N at a time on a local Dask cluster (default 1: in this process)")
    cluster_argument(p)
    p.set_defaults(func=run)


@dataclass(frozen=True)
class Bounds:
    """Manufacturability bounds that override every segment's design block (None: the block's, else
    the default): the string radius range [m], the minimum spacing [deg], the largest ``|turns|``
    and the shortest end point [m]."""

    radius: tuple[float, float] | None
    min_spacing_deg: float | None
    max_turns: float | None
    min_end: float | None

    def overrides(self) -> dict[str, Any]:
        """As :func:`~iscr_fusion.evaluation.design.segment_constraints` takes them."""
        return {"radius": list(self.radius) if self.radius is not None else None,
                "min_spacing_deg": self.min_spacing_deg, "max_turns": self.max_turns, "min_end": self.min_end}


@dataclass(frozen=True)
class DesignOptions:
    """``design``: the robot description and the designed one (``out``), the plot, the number of
    strings (None: as now), the workspace (a scenario, else random shapes of ``bend_deg``), the
    optimiser (criterion, routing family, knots, starts, seed), the axial strain, the sigma of new
    strings, the :class:`Bounds`, ``--force``, ``--json``, ``--quiet``, and where the optimiser
    starts run (``--jobs``, ``--cluster``)."""

    robot: Path
    out: Path
    plot: Path
    strings: int | None
    workspace: str | None
    shapes: int
    bend_deg: float
    criterion: str
    routing: str
    knots: int
    starts: int
    seed: int
    axial_strain: tuple[float, ...] | None
    string_sigma: float | None
    bounds: Bounds
    force: bool
    json: bool
    quiet: bool
    engine: Engine = IN_PROCESS

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> DesignOptions:
        """From the parsed arguments (``--robot`` defaults to the shipped robot, ``--plot`` to
        ``<out>_tip_std.png`` beside ``--out``)."""
        out = Path(args.out)
        plot = Path(args.plot) if args.plot is not None else out.with_name(f"{out.stem}_tip_std.png")
        bounds = Bounds(None if args.radius is None else (float(args.radius[0]), float(args.radius[1])),
                        args.min_spacing_deg, args.max_turns, args.min_end)
        return cls(arguments.robot_path(args.robot), out, plot, args.strings, args.workspace, int(args.shapes),
                   float(args.bend_deg), str(args.criterion), str(args.routing), int(args.knots), int(args.starts),
                   int(args.seed), None if args.axial_strain is None else tuple(args.axial_strain),
                   args.string_sigma, bounds, bool(args.force), bool(args.json), bool(args.quiet), engine_of(args))

    def command_line(self) -> str:
        """The command that designs the same routing (for the designed description's header)."""
        b = self.bounds
        strain = " ".join(f"{e:g}" for e in self.axial_strain) if self.axial_strain else None
        parts = ["iscr-fusion design", f"--robot {self.robot}", f"--out {self.out}"]
        for flag, value in (("--strings", self.strings), ("--workspace", self.workspace), ("--shapes", self.shapes),
                            ("--criterion", self.criterion), ("--routing", self.routing), ("--starts", self.starts),
                            ("--seed", self.seed), ("--axial-strain", strain), ("--string-sigma", self.string_sigma),
                            ("--min-spacing-deg", b.min_spacing_deg), ("--max-turns", b.max_turns),
                            ("--min-end", b.min_end)):
            if value is not None:
                parts.append(f"{flag} {value}")
        if self.workspace is None:
            parts.append(f"--bend-deg {self.bend_deg:g}")
        if self.routing == "table":
            parts.append(f"--knots {self.knots}")
        if b.radius is not None:
            lo, hi = b.radius
            parts.append(f"--radius {lo:g} {hi:g}")
        return " ".join(parts)


@dataclass(frozen=True)
class Workspace:
    """The workspace shapes (robot states, besides the straight robot), the axial strain of each
    segment (per shape, or one magnitude; empty: none) and a label for the reports."""

    shapes: list[Array]
    strain: dict[str, Any]  # float, or an array per shape (design_robot's axial_strain)
    label: str


def run(args: argparse.Namespace) -> int:
    return design_command(DesignOptions.from_args(args))


def _scenario_path(workspace: str) -> Path:
    """The scenario of ``--workspace``: a file, else a shipped scenario's name."""
    from ...resources import scenario_file
    given = Path(workspace)
    path = given if given.suffix in (".yaml", ".yml") or given.exists() else scenario_file(workspace)
    if not path.exists():
        raise IscrFusionError(f"{workspace}: no such scenario file or shipped scenario")
    return path


def _workspace(opts: DesignOptions, robot: Robot, scenario_path: Path | None) -> Workspace:
    """The straight robot's workspace of ``opts``: the scenario's samples through the Cosserat rod
    (their axial strain), or random bent shapes; an ``--axial-strain`` replaces the strain."""
    import numpy as np

    from ...evaluation import design as dz
    from ...evaluation.observability import bent_samples
    strain: dict[str, Any] = {}
    if scenario_path is not None:
        from ...simulation.scenario import Scenario
        from ...simulation.workspace import scenario_workspace
        scenario = Scenario.from_yaml(scenario_path)
        ws = scenario_workspace(robot, scenario, opts.shapes)
        shapes = list(ws.states)
        strain = {name: np.concatenate([[0.0], e]) for name, e in ws.axial_strain.items()}  # straight: no load
        label = f"scenario {scenario.name}, {len(shapes)} samples"
    else:
        shapes = list(bent_samples(robot, opts.shapes, opts.bend_deg, np.random.default_rng(opts.seed)))
        label = f"{len(shapes)} random shapes of about {opts.bend_deg:g} deg"
    if opts.axial_strain is not None:
        eps = list(opts.axial_strain)
        if len(eps) not in (1, len(robot.segments)) or not np.all(np.isfinite(eps)):
            raise dz.DesignError(f"--axial-strain needs one finite value or one per segment ({len(robot.segments)}), "
                                 f"got {' '.join(f'{e:g}' for e in eps)}")
        strain = {s.name: abs(eps[i if len(eps) > 1 else 0]) for i, s in enumerate(robot.segments)}
    return Workspace(shapes, strain, label)


def design_command(opts: DesignOptions) -> int:
    """Design the routings (see the command's description): the pre-flight, the optimisation, then
    the designed description and the plot written together (all or nothing); the exit status."""
    import time

    import numpy as np

    from ...evaluation import design as dz
    from ...evaluation.observability import analyze_robot
    from ...io.descriptions import load_round_trip, plain, write_edited
    from ...io.routing_edit import set_strings
    from ...kinematics.robot import Robot
    from ..outputs import writing
    from ..preflight import file_input, file_output, preflight
    from ..progress import Progress

    t_all = time.perf_counter()
    if opts.plot.suffix.lower() != ".png":
        raise OutputError(f"{opts.plot}: the plot must be a .png file")
    scenario_path = _scenario_path(opts.workspace) if opts.workspace is not None else None
    outs = preflight([file_input(opts.robot, "robot description"), file_input(scenario_path, "scenario")],
                     [file_output(opts.out, "--out"), file_output(opts.plot, "--plot")], opts.force)
    b = opts.bounds
    if b.max_turns is not None and b.max_turns < 0:
        raise dz.DesignError(f"--max-turns must be >= 0, got {b.max_turns:g}")
    robot = Robot.from_yaml(opts.robot)
    _, doc = load_round_trip(opts.robot)  # read as every command reads it, before any work
    segs = [s for s in robot.segments if len(s.strings) or opts.strings]
    constraints = {s.name: dz.segment_constraints(robot, s, b.overrides()) for s in segs}
    for s in segs:  # bounds that no routing satisfies: before any work
        constraints[s.name].check(opts.strings or len(s.strings), s.length, s.name)
    ws = _workspace(opts, robot, scenario_path)
    states = [robot.zero_state(), *ws.shapes]

    with Progress("design", quiet=opts.quiet or opts.json, unit="start") as bar:
        result = dz.design_robot(robot, states, opts.criterion, opts.strings, constraints, opts.starts, opts.seed,
                                 opts.routing, opts.knots, opts.string_sigma, bar.callback, ws.strain, opts.engine)

    def edit(doc: Any) -> None:
        for sd in result.segments:
            set_strings(doc, sd.name, [dict(name=s.name, sigma=s.sigma, **s.fields(sd.length)) for s in sd.after])

    edit(doc)
    designed = Robot.from_dict(plain(doc))
    before = analyze_robot(robot, states=ws.shapes, workspace=ws.label)
    after = analyze_robot(designed, states=ws.shapes, workspace=ws.label)
    rows = dz.comparison((robot, designed), (before, after))
    key = dz.REPORT_SET
    r0, r1 = rows["robot"]["before"]["tip_std_mm"][key], rows["robot"]["after"]["tip_std_mm"][key]
    cmd = opts.command_line()
    header = (f"Strings routed by `{cmd}`\n"
              f"(criterion {opts.criterion}, workspace: the straight robot and {ws.label}). Predicted robot tip std "
              f"[mm], {key},\nstraight / bent median / bent max: before {_triple(r0)}, after {_triple(r1)}.\n")

    from ...viz.plots import design_plot
    tips = np.array([robot.tip(x)[:3, 3] for x in ws.shapes])
    with outs, writing():
        write_edited(opts.robot, outs.staged(opts.out), edit, header=header)
        design_plot(tips, np.array(before.robot_tip_std_mm_samples[key]), np.array(after.robot_tip_std_mm_samples[key]),
                    outs.staged(opts.plot), f"{robot.name}: predicted tip std ({key}) before and after the "
                    f"routing design\nworkspace: {ws.label}; {len(robot.string_names)} -> "
                    f"{len(designed.string_names)} strings",
                    straight=(float(before.robot_tip_std_mm[key]), float(after.robot_tip_std_mm[key])))
        outs.commit()
    elapsed = time.perf_counter() - t_all

    if opts.json:
        print(json.dumps({"robot": robot.name, "input": str(opts.robot), "out": str(opts.out),
                          "plot": str(opts.plot), "criterion": opts.criterion, "routing": opts.routing,
                          "seed": opts.seed, "workspace": ws.label, "shapes": len(states), "starts": opts.starts,
                          "optimiser_s": result.elapsed_s, "elapsed_s": elapsed, "command": cmd,
                          "segments": [s.to_dict() for s in result.segments], "table": rows}, indent=2))
    elif not opts.quiet:
        print(_report(result, rows, Written(ws.label, len(states), elapsed, opts.out, opts.plot)))
    return 0


@dataclass(frozen=True)
class Written:
    """What the report says of the run: the workspace label, the number of shapes, the seconds in
    all and the files written."""

    workspace: str
    n_states: int
    elapsed_s: float
    out: Path
    plot: Path


def _triple(t: dict[str, float | None]) -> str:
    return " / ".join("unobs." if t[k] is None else f"{t[k]:.2f}" for k in ("straight", "bent_median", "bent_max"))


def _report(result: Any, rows: dict[str, Any], w: Written) -> str:
    from ...evaluation.design import FIGURE_UNITS, format_comparison
    lines = [f"Routing design of robot {result.robot!r}: criterion {result.criterion}, {result.family} routing, "
             f"workspace: the straight robot and {w.workspace} ({w.n_states} shapes), seed {result.seed}; "
             f"optimised in {result.elapsed_s:.1f} s",
             ""]
    for sd in result.segments:
        c = sd.constraints
        r_min, r_max = c.radius
        lines.append(f"segment {sd.name}: radius {r_min * 1e3:g}..{r_max * 1e3:g} mm, spacing >= "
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
              "frame, robot tip in the base frame", f"wrote {w.out} and {w.plot} ({w.elapsed_s:.1f} s in all)"]
    return "\n".join(lines)
