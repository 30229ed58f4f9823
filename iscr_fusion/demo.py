"""``iscr-fusion demo`` / ``make demo``: the whole pipeline on the default robot.

1. simulate a Cosserat-truth recording with a tip load that comes and goes
   (``datasets/scenarios/tip_load.yaml``);
2. run the EKF (``track``), the factor-graph smoother (``smooth``) and the per-sample static
   solve (the seed's baseline) on it;
3. evaluate all three against the truth; write bags, ``.rrd`` recordings, PNG plots and
   ``summary.md`` ranking the methods by measured tip error.

Everything is written into a temporary folder that replaces ``--out`` only when complete; an
existing ``--out`` is replaced only if it is empty or an earlier demo output (has ``summary.md``).
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path
from typing import Any


from .bag import read_for_robot, write_estimates
from .errors import IscrFusionError
from .evaluate import Evaluation, evaluate_bags, plot
from .pipeline import RunResult, run_static, run_tracker, to_estimates
from .robot import Robot
from .scenario import Scenario
from .simulate import simulate, write_simulation
from .smoother import Smoother

SCENARIO = Path(__file__).resolve().parents[1] / "datasets" / "scenarios" / "tip_load.yaml"
LABELS = {"smoother": "factor-graph smoother (gtsam)", "ekf": "EKF (filterpy)", "static": "static solve per sample (seed)"}


def _comparison_plot(evs: dict[str, Evaluation], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 3.8))
    colors = {"smoother": "tab:green", "ekf": "tab:orange", "static": "tab:gray"}
    for name, ev in evs.items():
        ax.plot(ev.series["t_s"], ev.series["tip_error_mm"], lw=0.8, color=colors[name],
                label=f"{LABELS[name]}: RMS {ev.tip_position.rms:.2f} mm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip position error [mm]")
    ax.set_title("Cosserat-rod truth, tip load 6-14 s: tip error of the three methods")
    ax.axvspan(6.0, 14.0, color="tab:blue", alpha=0.07, label="tip load on")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    p = out / "comparison_tip_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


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
    lines += ["", f"Expected 2-sigma coverage of a consistent 3D estimate: {100 * evs[ranked[0]].expected_coverage_2sigma:.1f}%; "
              "the NEES band of the mean is in each method's plot.", "",
              "The truth is a quasi-static Cosserat rod with shear and extension under tendon tensions and the tip "
              "load; the estimators use the modal (Chebyshev) model, so the errors include real model error.", "",
              "Files: `recording/` (input bag with truth), `<method>/` (estimate bags), `ekf.rrd`, `smoother.rrd` "
              "(open with `rerun FILE.rrd`), `plots/`.", "",
              "![tip error](plots/comparison_tip_error.png)", ""]
    return "\n".join(lines)


def run_demo(args: Any) -> int:
    """Run the demo (see the module docstring); returns the exit status."""
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "summary.md").exists())):
        raise IscrFusionError(f"{out}: exists and is not an earlier demo output (no summary.md); "
                              "choose another --out")
    robot = Robot.from_yaml(args.robot)
    scenario = Scenario.from_yaml(SCENARIO)
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    say = (lambda *a: None) if args.quiet else (lambda m: print(m, flush=True))
    t_all = time.perf_counter()
    try:
        say(f"[1/4] simulating {args.duration:g} s of Cosserat-rod truth ({scenario.name}) ...")
        t0 = time.perf_counter()
        sim = simulate(robot, duration=args.duration, rate=args.rate, seed=args.seed, truth="cosserat",
                       scenario=scenario)
        bag = tmp / "recording"
        write_simulation(sim, bag)
        say(f"      {len(sim.strings)} strings messages in {time.perf_counter() - t0:.1f} s")
        rec = read_for_robot(bag, robot)
        results: dict[str, RunResult] = {}
        runtimes: dict[str, float] = {}
        say("[2/4] running the EKF, the smoother and the static solve ...")
        for name, fn in (("ekf", lambda: run_tracker(robot, rec)),
                         ("smoother", lambda: Smoother(robot).smooth(rec)),
                         ("static", lambda: run_static(robot, rec))):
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
                from .viz import log_run
                log_run(robot, rec, res, ests, rrd=tmp / f"{name}.rrd")
        say("[4/4] evaluating ...")
        for name in results:
            evs[name] = evaluate_bags(tmp / name, bag, robot)
            plot(evs[name], tmp / "plots", name)
        _comparison_plot(evs, tmp / "plots")
        meta = {"robot": robot.name, "scenario": scenario.name, "duration": args.duration, "rate": args.rate,
                "seed": args.seed, "states": len(sim.strings)}
        md = summary_markdown(evs, runtimes, meta)
        (tmp / "summary.md").write_text(md)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if not args.quiet:
        print()
        print(md)
        print(f"demo finished in {time.perf_counter() - t_all:.0f} s; outputs in {out}/", file=sys.stderr)
    return 0
