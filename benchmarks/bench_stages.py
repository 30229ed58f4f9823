"""Where ``track`` and ``smooth`` spend their time: reading, the estimator, propagation, writing.

``python benchmarks/bench_stages.py``.  In one process, on the recordings of
``bench_commands.long_recording`` (50 Hz, no truth topics): the stages of a run one after the
other on the same data, each timed in CPU seconds (``time.process_time``: less moved by the other
processes of a shared machine than wall time), warm (a short run first loads the compiled
kernels):

* ``track`` of 60 s (3,000 estimates): reading the bag (streamed), the EKF, the propagation to the
  tip and backbone with their covariances, writing the estimate bag with ``/tf``;
* ``smooth`` of 200 s (10,000 states): reading (held), the batch smoother (its EKF initialisation
  included), propagation, writing.

Rows are CPU seconds and each stage's share of the estimator's time; ``run_all.py --baseline``
puts another tree's beside them.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit, row
from bench_commands import ROBOT, long_recording


def stages_track(bag: Path, out: Path) -> dict[str, float]:
    from iscr_fusion.estimation.online import OnlineSession
    from iscr_fusion.estimation.propagate import propagate_stream, strain_columns
    from iscr_fusion.io.bags import stream_for_robot, write_estimates
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOT)
    clock = time.process_time
    with stream_for_robot(bag, robot) as s:  # warm: the reader's and the kernels' first calls
        warm = [m for _, m in zip(range(40), s)]
    session = OnlineSession(robot, keep=False)
    layout = session.tracker.layout
    ests = list(session.run(warm))
    strain = strain_columns(robot, layout.names)
    write_estimates(out / "warm", propagate_stream(robot, ests, layout.n_q, strain=strain), robot.base_frame,
                    robot=robot)
    t = clock()
    with stream_for_robot(bag, robot) as s:
        ms = list(s)
    read = clock() - t
    session = OnlineSession(robot, keep=False)
    t = clock()
    ests = list(session.run(ms))
    ekf = clock() - t
    t = clock()
    props = list(propagate_stream(robot, ests, layout.n_q, strain=strain))
    prop = clock() - t
    t = clock()
    write_estimates(out / "track", props, robot.base_frame, robot=robot)
    write = clock() - t
    return {"read": read, "estimator": ekf, "propagate": prop, "write": write, "n": len(props)}


def stages_smooth(bag: Path, out: Path) -> dict[str, float]:
    from iscr_fusion.estimation.propagate import to_estimates
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.io.bags import read_for_robot, write_estimates
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOT)
    clock = time.process_time
    t = clock()
    rec = read_for_robot(bag, robot, truth=False)
    read = clock() - t
    t = clock()
    res = Smoother(robot).smooth(rec.measurements)
    smooth = clock() - t
    t = clock()
    ests = to_estimates(robot, res)
    prop = clock() - t
    t = clock()
    write_estimates(out / "smooth", ests, robot.base_frame, robot=robot)
    write = clock() - t
    return {"read": read, "estimator": smooth, "propagate": prop, "write": write, "n": len(ests)}


def measure() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for key, what, fn, bag in (("track", "track of 60 s (3,000 estimates)", stages_track, long_recording(60)),
                                   ("smooth", "smooth of 200 s (10,000 states)", stages_smooth, long_recording(200))):
            out = Path(d) / key
            out.mkdir()
            st = fn(bag, out)
            est = st["estimator"]
            rows.append(row(f"stage.{key}.estimator", "stages", f"{what}: the estimator", est, "CPU s", None,
                            "EKF" if key == "track" else "smoother, its EKF initialisation included"))
            for stage in ("read", "propagate", "write"):
                label = f"  {key}: {stage}" + (" (the estimate bag with /tf)" if stage == "write" else "")
                rows.append(row(f"stage.{key}.{stage}", "stages", label, st[stage], "CPU s", None,
                                f"{st[stage] / est:.0%} of the estimator's"))
            shutil.rmtree(out, ignore_errors=True)
    return rows


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    emit(measure(), "stages of track and smooth")
