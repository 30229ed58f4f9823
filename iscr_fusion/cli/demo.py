"""``iscr-fusion demo`` / ``make demo``: the whole pipeline on the default robot.

1. simulate a Cosserat-truth recording with a tip load that comes and goes
   (``datasets/scenarios/tip_load.yaml``, shipped in the package);
2. run the EKF (``track``), the factor-graph smoother (``smooth``) and the per-sample static
   solve (the seed's baseline) on it;
3. evaluate all three against the truth; write bags, ``.rrd`` recordings, PNG plots and
   ``summary.md`` ranking the methods by measured tip error.

Everything is written into a staging folder that replaces ``--out`` only when complete
(:class:`~iscr_fusion.cli.outputs.OutputSet`); an existing ``--out`` is replaced only if it is
empty or an earlier demo output (``summary.md`` and only the demo's own entries).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..estimation.propagate import to_estimates
from ..estimation.replay import run_static, run_tracker
from ..estimation.smoother import Smoother
from ..estimation.types import RunResult
from ..evaluation.metrics import Evaluation
from ..io.bags import read_for_robot, write_estimates, write_simulation
from ..kinematics.robot import Robot
from ..resources import scenario_file
from ..simulation.scenario import Scenario
from ..simulation.simulate import simulate
from ..viz.plots import comparison_plot, plot
from .commands.evaluate import evaluate_bags
from .outputs import writing
from .preflight import OUT_DEMO, Output, file_input, preflight

SCENARIO = "tip_load"
LOAD_ON_S = (6.0, 14.0)
"""When the scenario's tip load is on [s] (shaded in the comparison plot)."""
LABELS = {"smoother": "factor-graph smoother (gtsam)", "ekf": "EKF (filterpy)",
          "static": "static solve per sample (seed)"}


def summary_markdown(evs: dict[str, Evaluation], runtimes: dict[str, float], meta: dict[str, Any]) -> str:
    """The demo's Markdown summary: a table ranked by tip RMS error."""
    ranked = sorted(evs, key=lambda k: evs[k].tip_position.rms)
    lines = ["# iscr-fusion demo", "",
             f"Robot `{meta['robot']}`, Cosserat-rod truth (scenario `{meta['scenario']}`: a tip load that comes "
             f"and goes), {meta['duration']:g} s at {meta['rate']:g} Hz, seed {meta['seed']}; "
             f"{meta['states']} strings messages.", "",
             "Ranked by measured tip position RMS error (lower is better):", "",
             "| rank | method | tip RMS [mm] | tip mean [mm] | tip max [mm] | orientation RMS [deg] | "
             "tip NEES (3 dof) | 2-sigma coverage | run time [s] |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for i, k in enumerate(ranked, 1):
        ev = evs[k]
        lines.append(f"| {i} | {LABELS[k]} | {ev.tip_position.rms:.2f} | {ev.tip_position.mean:.2f} | "
                     f"{ev.tip_position.max:.2f} | {ev.tip_orientation.rms:.2f} | {ev.nees_position:.2f} | "
                     f"{100 * ev.coverage_tip_2sigma:.0f}% | {runtimes[k]:.1f} |")
    expected = 100 * evs[ranked[0]].expected_coverage_2sigma
    lines += ["", f"Expected 2-sigma coverage of a consistent 3D estimate: {expected:.1f}%; "
              "the NEES band of the mean is in each method's plot.", "",
              "The truth is a quasi-static Cosserat rod with shear and extension under tendon tensions and the tip "
              "load; the estimators use the modal (Chebyshev) model, so the errors include real model error.", "",
              "Files: `recording/` (input bag with truth), `<method>/` (estimate bags), `ekf.rrd`, `smoother.rrd` "
              "(open with `rerun FILE.rrd`), `plots/`.", "",
              "![tip error](plots/comparison_tip_error.png)", ""]
    return "\n".join(lines)


def run_demo(out: Path, robot_path: Path, duration: float, rate: float, seed: int, quiet: bool) -> int:
    """Run the demo (see the module docstring); returns the exit status."""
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
        sim = simulate(robot, duration=duration, rate=rate, seed=seed, truth="cosserat",
                       scenario=scenario)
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
        for name, fn in runs:
            t0 = time.perf_counter()
            results[name] = fn()
            runtimes[name] = time.perf_counter() - t0
            say(f"      {LABELS[name]}: {runtimes[name]:.1f} s")
        say("[3/4] writing estimate bags and rerun recordings ...")
        evs: dict[str, Evaluation] = {}
        for name, res in results.items():
            ests = to_estimates(robot, res)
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
        (tmp / "summary.md").write_text(md)
        outs.commit()
    if not quiet:
        print()
        print(md)
        print(f"demo finished in {time.perf_counter() - t_all:.0f} s; outputs in {out}/", file=sys.stderr)
    return 0
