"""End-to-end commands: wall time against the estimator's own time, start-up, memory, ``--jobs``.

``python benchmarks/bench_commands.py [--quick]``.  Every command runs as its own process
(``python -m iscr_fusion``, the tree on ``PYTHONPATH``) and its wall time and peak resident
memory are measured from outside (``os.wait4``); the estimator's own time is what the command's
summary reports (``... in X s``).  Rows:

* ``track`` and ``smooth`` (and ``smooth --window 1``) of the issue's recording
  (``simulate --robot iscr.yaml --duration 40 --rate 50 --truth modal --seed 1``, 2,001 strings
  messages, truth topics included): wall, estimator, their ratio (aim <= 1.5);
* start-up: ``iscr-fusion --help`` and ``analyze`` (wall), and the import time of
  ``iscr_fusion.cli`` from ``python -X importtime`` (its cumulative microseconds);
* a fresh process that imports the kinematics, loads the robot and makes its first kinematics
  calls: with an empty numba cache (the compile) and with the cache on disk;
* ``track`` of a one-minute and of a one-hour recording (3,000 and 180,000 strings messages,
  no truth topics: written here in numpy): peak memory, and their ratio (aim <= 1.2);
* four recordings of 60 s smoothed with ``--jobs 1`` and ``--jobs 2``: wall of each (each job is
  a process that imports the estimators: about a second before it starts);
* the aims of issue 20 (recordings at 50 Hz without truth topics, written here in numpy; every
  run writes its estimate bag, ``/tf`` included): ``track`` of a 1 s recording against
  ``python -c "import numpy"`` (best of 3 each, interleaved; aim: at most 1.0 s more), with the
  import of ``scipy.stats`` alone beside it (filterpy's EKF module imports it); ``track`` of a
  10-minute recording against its EKF's own time (aim <= 1.2x); ``smooth`` of 10,000 states
  (200 s) against the smoother's own time, its initialisation included (aim <= 1.3x).

With ``--quick`` the one-hour recording and the ``--jobs`` rows are left out; ``--aims`` runs only
the aims' rows.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit, row, run_measured

ROOT = Path(__file__).resolve().parents[1]
ROBOT = str(ROOT / "datasets" / "robots" / "iscr.yaml")
CACHE = Path(tempfile.gettempdir()) / "iscr-fusion-bench"
"""Recordings made once and reused by later runs (and by the baseline tree's run)."""


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "iscr_fusion", *args]


def estimator_s(stdout: str) -> float:
    m = re.search(r"estimates from \d+ messages .*? in ([0-9.]+) s", stdout)
    if not m:
        raise RuntimeError(f"no estimator time in: {stdout[:500]}")
    return float(m.group(1))


def recording40() -> Path:
    path = CACHE / "rec40"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        tmp = CACHE / "rec40.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        run_measured(cli("simulate", "--robot", ROBOT, "--duration", "40", "--rate", "50", "--truth", "modal",
                         "--seed", "1", "--out", str(tmp), "--quiet"))
        tmp.rename(path)
    return path


def long_recording(seconds: int) -> Path:
    """A recording of ``seconds`` at 50 Hz (strings of both segments; encoders and tendons at
    50 Hz), readings of a smooth modal trajectory with the described noise, written in numpy."""
    path = CACHE / f"long{seconds}"
    if path.exists():
        return path
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    from iscr_fusion.io import wire
    from iscr_fusion.io.bags import BagWriter
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOT)
    layout = StateLayout(robot)
    suite = SensorSuite(layout)
    rng = np.random.default_rng(7)
    n = seconds * 50
    t = np.arange(n) * 0.02
    freq = rng.uniform(0.03, 0.3, (robot.state_size, 3))
    amp = np.where([nm in robot.joint_names for nm in robot.state_names], 0.25, 3.0)
    strings = set(robot.string_names)
    tmp = CACHE / f"long{seconds}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    CACHE.mkdir(parents=True, exist_ok=True)
    t0 = 1_700_000_000_000_000_000
    with BagWriter(tmp) as w:
        for c0 in range(0, n, 4096):
            tt = t[c0:c0 + 4096]
            X = np.zeros((len(tt), layout.size))  # the axial strains (if estimated) stay zero
            X[:, : robot.state_size] = (amp[:, None] * np.sin(2 * np.pi * freq[:, :, None] * tt).sum(axis=1) / 3).T
            vals, names = [], []
            for m in suite.models:
                h, _ = m.evaluate_all(X)
                vals.append(h + rng.normal(size=h.shape) * m.sigma)
                names += m.names
            Z = np.concatenate(vals, axis=1)
            s_idx = [i for i, nm in enumerate(names) if nm in strings]
            j_idx = [i for i, nm in enumerate(names) if nm not in strings]
            s_names, j_names = [names[i] for i in s_idx], [names[i] for i in j_idx]
            for k, tk in enumerate(tt):
                ns = t0 + int(round(tk * 1e9))
                w.write_raw(robot.topics["strings"], wire.JOINT_STATE,
                            wire.encode_joint_state(ns, "base", s_names, Z[k, s_idx], False), ns)
                w.write_raw(robot.topics["joints"], wire.JOINT_STATE,
                            wire.encode_joint_state(ns, "base", j_names, Z[k, j_idx], False), ns)
    tmp.rename(path)
    return path


def importtime_us(*modules: str, after: str = "") -> float:
    """Cumulative import time [us] of ``modules`` from ``python -X importtime`` (best of 3), imported
    after the module ``after`` (if given)."""
    best = float("inf")
    code = (f"import {after}; " if after else "") + "import " + ", ".join(modules)
    for _ in range(3):
        _, _, _, err = run_measured([sys.executable, "-X", "importtime", "-c", code])
        total = 0
        for line in err.splitlines():
            m = re.match(r"import time:\s+\d+ \|\s+(\d+) \| (\S+)$", line.rstrip())
            if m and m.group(2) in modules:
                total += int(m.group(1))
        best = min(best, total)
    return best


def imports_by_package(cmd: list[str]) -> tuple[float, list[tuple[str, float]]]:
    """``cmd`` (a ``python -m ...`` command) run under ``-X importtime`` (least total of 3): the
    import time [s] and its split by top-level package, largest first."""
    best: tuple[float, list[tuple[str, float]]] | None = None
    for _ in range(3):
        _, _, _, err = run_measured([cmd[0], "-X", "importtime", *cmd[1:]])
        by: dict[str, float] = {}
        for line in err.splitlines():
            m = re.match(r"import time:\s+(\d+) \|\s+\d+ \| *(\S+)$", line.rstrip())
            if m:
                top = m.group(2).split(".")[0]
                by[top] = by.get(top, 0.0) + int(m.group(1)) / 1e6
        total = sum(by.values())
        if best is None or total < best[0]:
            best = (total, sorted(by.items(), key=lambda kv: -kv[1]))
    assert best is not None
    return best


def wall_and_cpu(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) [s] of a child process running ``cmd``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = run_measured(cmd)[0]
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def aims() -> list[dict]:
    """The rows of the aims (module docstring)."""
    rows = []
    g = "aims"
    short, ten, states = long_recording(1), long_recording(600), long_recording(200)
    numpy_runs, track_runs = [], []
    with tempfile.TemporaryDirectory() as d:
        for i in range(3):  # interleaved: the machine's load moves both alike
            numpy_runs.append(wall_and_cpu([sys.executable, "-c", "import numpy"]))
            track_runs.append(wall_and_cpu(cli("track", str(short), "--robot", ROBOT, "--out", str(Path(d) / f"s{i}"),
                                               "--quiet")))
        (numpy_s, numpy_cpu), (track_s, track_cpu) = min(numpy_runs), min(track_runs)
        rows.append(row("aim.start", g, "track of a 1 s recording (50 strings messages): wall - that of "
                        "python -c 'import numpy'", track_s - numpy_s, "s", "<= 1.0",
                        f"track {track_s:.2f} s, numpy {numpy_s:.2f} s"))
        rows.append(row("aim.start.cpu", g, "  the same in CPU time (user + system)", track_cpu - numpy_cpu, "s", None,
                        f"track {track_cpu:.2f} s, numpy {numpy_cpu:.2f} s"))
        stats_s = importtime_us("scipy.stats", after="numpy") / 1e6
        rows.append(row("aim.start.scipy_stats", g, "  of it: import scipy.stats after numpy (filterpy's EKF module "
                        "imports it; python -X importtime, cumulative)", stats_s, "s"))
        total, by = imports_by_package(cli("track", str(short), "--robot", ROBOT, "--out", str(Path(d) / "imp"),
                                           "--force", "--quiet"))
        rows.append(row("aim.start.imports", g, "  its imports (python -X importtime, self times summed)", total, "s",
                        None, ", ".join(f"{k} {v:.2f}" for k, v in by[:6])))
        for key, what, cmd, rec, aim in (("aim.track600", "track of a 10-minute recording (30,000 strings messages)",
                                          "track", ten, "<= 1.2"),
                                         ("aim.smooth10k", "smooth of 10,000 states (200 s), initialisation included",
                                          "smooth", states, "<= 1.3")):
            wall, peak, stdout, _ = run_measured(cli(cmd, str(rec), "--robot", ROBOT, "--out", str(Path(d) / key)),
                                                 timeout=7200)
            est = estimator_s(stdout)
            rows.append(row(key, g, f"{what}: wall / the estimator's own time", wall / est, "x", aim,
                            f"wall {wall:.1f} s, estimator {est:.1f} s, peak RSS {peak:.0f} MB"))
    return rows


def measure(quick: bool = False) -> list[dict]:
    rows = []
    g = "commands"
    rec = recording40()
    with tempfile.TemporaryDirectory() as d:
        for key, what, extra in (("track", "track", []), ("smooth", "smooth", []),
                                 ("smooth_window", "smooth --window 1", ["--window", "1"])):
            cmd = key.split("_")[0]
            best = None
            for i in range(2):  # best of 2
                out = Path(d) / f"{key}{i}"
                wall, peak, stdout, _ = run_measured(cli(cmd, str(rec), "--robot", ROBOT, "--out", str(out), *extra))
                est = estimator_s(stdout)
                if best is None or wall < best[0]:
                    best = (wall, est, peak)
            assert best is not None
            wall, est, peak = best
            rows.append(row(f"cmd.{key}", g, f"{what} of the 40 s recording: wall", wall, "s", None,
                            f"estimator {est:.2f} s, peak RSS {peak:.0f} MB"))
            rows.append(row(f"cmd.{key}.ratio", g, f"  {what}: wall / the estimator's own time", wall / est, "x",
                            "<= 1.5" if key != "smooth_window" else None))
    walls = [run_measured(cli("--help"))[0] for _ in range(3)]
    rows.append(row("start.help", "start-up", "iscr-fusion --help: wall", min(walls), "s"))
    rows.append(row("start.import_cli", "start-up", "import iscr_fusion.cli (python -X importtime, cumulative)",
                    importtime_us("iscr_fusion.cli") / 1e6, "s"))
    walls = [run_measured(cli("analyze", "--robot", ROBOT, "--samples", "5"))[0] for _ in range(3)]
    rows.append(row("start.analyze", "start-up", "iscr-fusion analyze --samples 5: wall", min(walls), "s"))
    code = ("import time; t = time.perf_counter(); import numpy as np; from iscr_fusion.kinematics.robot import Robot; "
            f"r = Robot.from_yaml({ROBOT!r}); x = np.zeros(13); r.tip_and_jacobian(x); r.backbone_and_jacobians(x); "
            "r.segments[0].strings.readings_and_jacobian(np.zeros(5)); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = {"NUMBA_CACHE_DIR": cache}
        cold = float(run_measured([sys.executable, "-c", code], env=env)[2].strip())
        warm = min(float(run_measured([sys.executable, "-c", code], env=env)[2].strip()) for _ in range(3))
    rows.append(row("start.kin_cold", "start-up", "fresh process: import, load the robot, first kinematics calls; "
                    "empty numba cache (compiles)", cold, "s", None, "once per machine: the cache is kept on disk"))
    rows.append(row("start.kin_warm", "start-up", "  the same with the compile cache on disk", warm, "s"))
    if not quick:
        minute, hour = long_recording(60), long_recording(3600)
        with tempfile.TemporaryDirectory() as d:
            _, m1, _, _ = run_measured(cli("track", str(minute), "--robot", ROBOT, "--out", str(Path(d) / "m"),
                                           "--quiet"))
            wall_h, mh, _, _ = run_measured(cli("track", str(hour), "--robot", ROBOT, "--out", str(Path(d) / "h"),
                                                "--quiet"), timeout=7200)
        rows.append(row("mem.minute", "memory", "track, one minute (3,000 strings messages): peak RSS", m1, "MB"))
        rows.append(row("mem.hour", "memory", "track, one hour (180,000 strings messages): peak RSS", mh, "MB", None,
                        f"wall {wall_h:.0f} s"))
        rows.append(row("mem.ratio", "memory", "  one hour / one minute", mh / m1, "x", "<= 1.2"))
        with tempfile.TemporaryDirectory() as d:
            bags = []
            for i in range(4):
                p = Path(d) / f"r{i}"
                run_measured(cli("simulate", "--robot", ROBOT, "--duration", "60", "--seed", str(i), "--out", str(p),
                                 "--frames-per-segment", "5", "--quiet"))
                bags.append(str(p))
            try:
                w1 = run_measured(cli("smooth", *bags, "--robot", ROBOT, "--out-dir", str(Path(d) / "j1"),
                                      "--jobs", "1", "--quiet"))[0]
                w2 = run_measured(cli("smooth", *bags, "--robot", ROBOT, "--out-dir", str(Path(d) / "j2"),
                                      "--jobs", "2", "--quiet"))[0]
            except RuntimeError:  # a tree without --out-dir/--jobs
                w1 = w2 = None
        rows.append(row("jobs.1", "many recordings", "smooth 4 recordings of 60 s, --jobs 1: wall", w1, "s"))
        rows.append(row("jobs.2", "many recordings", "  the same with --jobs 2 (2 cores)", w2, "s"))
    return rows + aims()


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    emit(aims() if "--aims" in sys.argv else measure("--quick" in sys.argv), "end-to-end commands")
