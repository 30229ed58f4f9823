"""The demo's routing-design section: the default robot beside its designed twin.

``robots/iscr_designed.yaml`` is the default robot with the strings ``iscr-fusion design`` routed
(``datasets/README.md``).  The rod's shape does not depend on the strings, so the same Cosserat
scenario and seed give the same truth; the section simulates the designed robot's readings, runs
the smoother and the EKF on them and tabulates both robots: string count, rank from the strings
alone, the predicted tip std (``analyze``: straight and the median over random bent shapes) and the
measured tip error, NEES and coverage of each method, with the designed/default ratio.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..estimation.propagate import to_estimates
from ..estimation.replay import run_tracker
from ..estimation.smoother import Smoother
from ..estimation.types import RunResult
from ..evaluation.metrics import Evaluation
from ..evaluation.observability import analyze_robot
from ..io.bags import read_for_robot, write_estimates, write_simulation
from ..kinematics.robot import Robot
from ..resources import robot_file
from ..simulation.scenario import Scenario
from ..simulation.simulate import Simulation, simulate
from .commands.evaluate import evaluate_bags

DESIGNED_ROBOT = "iscr_designed"
"""The shipped designed twin of the default robot."""
METHODS = {"smoother": "factor-graph smoother", "ekf": "EKF"}
SENSORS = "all sensors + prior"
DESIGN_HEADER = ("| robot | strings | rank from strings | predicted tip std straight / bent median [mm] | method | "
                 "tip RMS [mm] | tip max [mm] | tip NEES (3 dof) | 2-sigma coverage |")
"""The header row of the section's table (``summary.md``, ``design_table.md`` and the README's block)."""


def designed_twin(robot_path: Path) -> Path | None:
    """The designed twin of the demo's robot: the shipped one for the shipped default robot, else None."""
    try:
        same = robot_path.resolve() == robot_file().resolve()
    except OSError:
        return None
    return robot_file(DESIGNED_ROBOT) if same else None


@dataclass(frozen=True)
class DemoRecording:
    """How the demo's recordings are simulated: the Cosserat scenario, the duration [s], the
    strings rate [Hz] and the seed."""

    scenario: Scenario
    duration_s: float
    rate_hz: float
    seed: int

    def simulate(self, robot: Robot) -> Simulation:
        """The recording of ``robot`` (Cosserat-rod truth)."""
        return simulate(robot, duration=self.duration_s, rate=self.rate_hz, seed=self.seed, truth="cosserat",
                        scenario=self.scenario)


def design_section(robot: Robot, designed_path: Path, recording: DemoRecording, evs: dict[str, Evaluation],
                   out: Path, say: Callable[[str], None]) -> str:
    """Simulate, smooth and track the designed robot into ``out`` and return the Markdown section
    (``evs``: the default robot's evaluations by method)."""
    designed = Robot.from_yaml(designed_path)
    say(f"[design] the designed routing ({designed_path.name}): simulating the same scenario and seed, "
        "smoothing, tracking ...")
    sim = recording.simulate(designed)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "recording"
    write_simulation(sim, bag)
    msgs = read_for_robot(bag, designed).measurements
    evs_d: dict[str, Evaluation] = {}
    runs: dict[str, Callable[[], RunResult]] = {"smoother": lambda: Smoother(designed).smooth(msgs),
                                                "ekf": lambda: run_tracker(designed, msgs)}
    for name, run in runs.items():
        write_estimates(out / name, to_estimates(designed, run()), designed.base_frame)
        evs_d[name] = evaluate_bags(out / name, bag, designed)
    lines = ["## Routing design: the default robot beside its designed twin", "",
             f"`{designed_path.name}` is the default robot with the string routings of `iscr-fusion design` "
             "(datasets/README.md); tendons, joints and the rod are the same, so the same scenario and seed give the "
             "same Cosserat truth. Predicted: `analyze` (20 random bent shapes); measured: as above.", "",
             DESIGN_HEADER, "|---|---:|---:|---:|---|---:|---:|---:|---:|"]
    for label, r, e in (("default", robot, evs), ("designed", designed, evs_d)):
        rep = analyze_robot(r)
        rank = sum(s.rank for s in rep.segments)
        n = sum(len(s.coefficient_names) for s in rep.segments)
        pred = f"{rep.robot_tip_std_mm[SENSORS]:.2f} / {rep.robot_tip_std_mm_bent[SENSORS][0]:.2f}"
        for name, method in METHODS.items():
            ev = e[name]
            lines.append(f"| {label} | {len(r.string_names)} | {rank}/{n} | {pred} | {method} | "
                         f"{ev.tip_position.rms:.2f} | {ev.tip_position.max:.2f} | {ev.nees_position:.2f} | "
                         f"{100 * ev.coverage_tip_2sigma:.0f}% |")
    ratios = ", ".join(f"{METHODS[k]} {evs_d[k].tip_position.rms / evs[k].tip_position.rms:.2f}" for k in METHODS)
    lines += ["", f"Measured tip RMS ratio, designed / default: {ratios}. Files: `{out.name}/` (its recording "
              "and estimate bags).", ""]
    return "\n".join(lines)
