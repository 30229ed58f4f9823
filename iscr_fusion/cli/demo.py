"""``iscr-fusion demo`` / ``make demo``: the whole pipeline on the default robot.

1. simulate a Cosserat-truth recording with a tip load that comes and goes
   (``datasets/scenarios/tip_load.yaml``, shipped in the package);
2. run the EKF (``track``), the factor-graph smoother (``smooth``) and the per-sample static
   solve (the seed's baseline) on it, then tune the noise on the recording (``tune``, no truth) and
   run the EKF and the smoother again with it;
3. evaluate them all against the truth; write bags, ``.rrd`` recordings, PNG plots,
   ``summary.md`` ranking the methods by measured tip error, and that ranking alone in
   ``table.md`` (``README.md`` includes it: ``make readme``; the design section's table likewise
   in ``design_table.md``);
4. for the shipped default robot, the same for its designed twin (:mod:`.demo_design`), side by side.

Everything is written into a staging folder that replaces ``--out`` only when complete
(:class:`~iscr_fusion.cli.outputs.OutputSet`); an existing ``--out`` is replaced only if it is
empty or an earlier demo output (``summary.md`` and only the demo's own entries).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..conventions import DEFAULT_PROPAGATION
from ..estimation.propagate import to_estimates
from ..estimation.replay import run_static, run_tracker
from ..estimation.smoother import Smoother
from ..estimation.tracker import TrackerParams
from ..estimation.types import RunResult
from ..evaluation.metrics import Evaluation
from ..io.bags import read_for_robot, write_estimates, write_simulation
from ..kinematics.robot import Robot
from ..resources import scenario_file
from ..simulation.scenario import Scenario
from ..viz.plots import comparison_plot, plot
from .commands.evaluate import evaluate_bags
from .demo_design import DESIGN_HEADER, DemoRecording, design_section, designed_twin
from .outputs import writing
from .preflight import OUT_DEMO, Output, file_input, preflight

SCENARIO = "tip_load"
LOAD_ON_S = (6.0, 14.0)
"""When the scenario's tip load is on [s] (shaded in the comparison plot)."""
LABELS = {"smoother": "factor-graph smoother (gtsam)", "ekf": "EKF (filterpy)",
          "static": "static solve per sample (seed)",
          "smoother_tuned": "factor-graph smoother, tuned noise", "ekf_tuned": "EKF, tuned noise"}


tuned_robots: dict[str, Robot] = {}
"""The tuned description each ``*_tuned`` run used (for its estimates)."""


def tuned_runs(robot: Robot, msgs: list[Any], say: Callable[[str], None]) -> list[tuple[str, Callable[[], RunResult]]]:
    """Tune the noise on the recording itself (no truth), then the EKF and the smoother with it."""
    from ..estimation.tune import tune
    t0 = time.perf_counter()
    res = tune(robot, msgs)
    tuned = res.tuned_robot
    say(f"      tuned the noise on the recording in {time.perf_counter() - t0:.1f} s: motion {res.motion}, "
        f"innovation log-likelihood {res.loglik_before:.0f} -> {res.loglik_after:.0f}")
    tuned_robots.clear()
    tuned_robots.update(ekf_tuned=tuned, smoother_tuned=tuned)
    return [("ekf_tuned", lambda: run_tracker(tuned, msgs, TrackerParams(motion=res.motion))),
            ("smoother_tuned", lambda: Smoother(tuned, motion=res.motion).smooth(msgs))]


RANKED_HEADER = ("| rank | method | tip RMS [mm] | tip mean [mm] | tip max [mm] | orientation RMS [deg] | "
                 "tip NEES (3 dof) | 2-sigma coverage | run time [s] |")
"""The header row of the ranked table (``summary.md``, ``table.md`` and the README's block)."""


def summary_markdown(evs: dict[str, Evaluation], runtimes: dict[str, float], meta: dict[str, Any]) -> str:
    """The demo's Markdown summary: a table ranked by tip RMS error."""
    ranked = sorted(evs, key=lambda k: evs[k].tip_position.rms)
    lines = ["# iscr-fusion demo", "",
             f"Robot `{meta['robot']}`, Cosserat-rod truth (scenario `{meta['scenario']}`: a tip load that comes "
             f"and goes), {meta['duration']:g} s at {meta['rate']:g} Hz, seed {meta['seed']}; "
             f"{meta['states']} strings messages.", "",
             "Ranked by measured tip position RMS error (lower is better):", "",
             RANKED_HEADER, "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for i, k in enumerate(ranked, 1):
        ev = evs[k]
        lines.append(f"| {i} | {LABELS[k]} | {ev.tip_position.rms:.2f} | {ev.tip_position.mean:.2f} | "
                     f"{ev.tip_position.max:.2f} | {ev.tip_orientation.rms:.2f} | {ev.nees_position:.2f} | "
                     f"{100 * ev.coverage_tip_2sigma:.0f}% | {runtimes[k]:.1f} |")
    pairs = [(k, f"{k}_tuned") for k in ("smoother", "ekf") if k in evs and f"{k}_tuned" in evs]
    if pairs:
        lines += ["", "Hand-set against tuned noise (`iscr-fusion tune` on this recording, no truth):", "",
                  "| method | tip RMS [mm] hand-set | tip RMS [mm] tuned | tip NEES hand-set | tip NEES tuned | "
                  "2-sigma coverage hand-set | tuned |", "|---|---:|---:|---:|---:|---:|---:|"]
        for k, kt in pairs:
            a, b = evs[k], evs[kt]
            lines.append(f"| {LABELS[k]} | {a.tip_position.rms:.2f} | {b.tip_position.rms:.2f} | "
                         f"{a.nees_position:.2f} | {b.nees_position:.2f} | {100 * a.coverage_tip_2sigma:.0f}% | "
                         f"{100 * b.coverage_tip_2sigma:.0f}% |")
    expected = 100 * evs[ranked[0]].expected_coverage_2sigma
    lines += ["", f"Expected 2-sigma coverage of a consistent 3D estimate: {expected:.1f}%; "
              "the NEES band of the mean is in each method's plot.", "",
              "The truth is a quasi-static Cosserat rod with shear and extension under tendon tensions and the tip "
              "load; the estimators use the modal (Chebyshev) model, so the errors include real model error.", "",
              "Hand-set noise is the description's; tuned noise was learnt from the recording itself by `iscr-fusion "
              "tune` (maximum innovation likelihood, no truth used). Tip covariances by first-order propagation.", "",
              "Files: `recording/` (input bag with truth), `<method>/` (estimate bags), `ekf.rrd`, `smoother.rrd` "
              "(open with `rerun FILE.rrd`), `plots/`.", "",
              "![tip error](plots/comparison_tip_error.png)", ""]
    return "\n".join(lines)


def table_markdown(summary: str, wall_s: float, header: str = RANKED_HEADER) -> str:
    """``table.md``: the table of ``summary`` (:func:`summary_markdown`) headed by ``header`` (the
    ranked one; ``design_table.md``: the design section's), under a line saying what ran, on what,
    and the whole demo's wall time ``wall_s`` [s] and this process's CPU time up to it (their ratio
    shows how much of a shared machine the demo had)."""
    import os
    import platform
    lines = summary.splitlines()
    start = lines.index(header)
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    load = f", load average {os.getloadavg()[0]:.1f} at the end" if hasattr(os, "getloadavg") else ""
    where = (f"Measured by `iscr-fusion demo` on {os.cpu_count()} cores ({platform.system()}, Python "
             f"{platform.python_version()}{load}): the whole demo took {wall_s:.0f} s of wall time, "
             f"{time.process_time():.0f} s of CPU. " + next(ln for ln in lines if ln.startswith("Robot `")))
    return "\n".join([where, "", *lines[start:end]]) + "\n"


@dataclass(frozen=True)
class DemoOptions:
    """``demo``: the output folder, the robot description, the recording's duration [s], strings
    rate [Hz] and seed, and ``--quiet``."""

    out: Path
    robot: Path
    duration_s: float
    rate_hz: float
    seed: int
    quiet: bool


def run_demo(opts: DemoOptions) -> int:
    """Run the demo (see the module docstring); returns the exit status."""
    out, robot_path, duration, rate, seed, quiet = (opts.out, opts.robot, opts.duration_s, opts.rate_hz, opts.seed,
                                                    opts.quiet)
    outs = preflight([file_input(robot_path, "robot description")], [Output(out, "--out", OUT_DEMO)])
    robot = Robot.from_yaml(robot_path)
    scenario = Scenario.from_yaml(scenario_file(SCENARIO))
    say: Callable[[str], None] = (lambda m: None) if quiet else (lambda m: print(m, flush=True))
    t_all = time.perf_counter()
    with outs, writing():
        tmp = outs.staged(out)
        tmp.mkdir()
        say(f"[1/4] simulating {duration:g} s of Cosserat-rod truth ({scenario.name}) ...")
        t0 = time.perf_counter()
        recording = DemoRecording(scenario, duration, rate, seed)
        sim = recording.simulate(robot)
        bag = tmp / "recording"
        write_simulation(sim, bag)
        say(f"      {len(sim.strings)} strings messages in {time.perf_counter() - t0:.1f} s")
        rec = read_for_robot(bag, robot)
        msgs = rec.measurements
        results: dict[str, RunResult] = {}
        runtimes: dict[str, float] = {}
        say("[2/4] running the EKF, the smoother and the static solve ...")
        runs: list[tuple[str, Callable[[], RunResult]]] = [
            ("ekf", lambda: run_tracker(robot, msgs)), ("smoother", lambda: Smoother(robot).smooth(msgs)),
            ("static", lambda: run_static(robot, msgs))]
        runs += tuned_runs(robot, msgs, say)
        for name, fn in runs:
            t0 = time.perf_counter()
            results[name] = fn()
            runtimes[name] = time.perf_counter() - t0
            say(f"      {LABELS[name]}: {runtimes[name]:.1f} s")
        say("[3/4] writing estimate bags and rerun recordings ...")
        evs: dict[str, Evaluation] = {}
        for name, res in results.items():
            ests = to_estimates(tuned_robots.get(name, robot), res, propagation=DEFAULT_PROPAGATION)
            write_estimates(tmp / name, ests, robot.base_frame)
            if name in ("ekf", "smoother"):
                from ..viz.rerun_log import log_run
                log_run(robot, res, ests, rec.truth_backbone, rrd=tmp / f"{name}.rrd")
        say("[4/4] evaluating ...")
        for name in results:
            evs[name] = evaluate_bags(tmp / name, bag, robot)
            plot(evs[name], tmp / "plots", name)
        comparison_plot(evs, LABELS, tmp / "plots", "Cosserat-rod truth, tip load 6-14 s: tip error of the three "
                        "methods", shade=LOAD_ON_S, shade_label="tip load on")
        meta = {"robot": robot.name, "scenario": scenario.name, "duration": duration, "rate": rate,
                "seed": seed, "states": len(sim.strings)}
        md = summary_markdown(evs, runtimes, meta)
        twin = designed_twin(robot_path)
        if twin is not None:
            md += "\n" + design_section(robot, twin, recording, evs, tmp / "designed", say)
        (tmp / "summary.md").write_text(md)
        wall = time.perf_counter() - t_all
        (tmp / "table.md").write_text(table_markdown(md, wall))
        if twin is not None:
            (tmp / "design_table.md").write_text(table_markdown(md, wall, DESIGN_HEADER))
        outs.commit()
    if not quiet:
        print()
        print(md)
        print(f"demo finished in {time.perf_counter() - t_all:.0f} s; outputs in {out}/", file=sys.stderr)
    return 0
