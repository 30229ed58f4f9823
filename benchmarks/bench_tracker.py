"""Tracker speed and accuracy beside the per-sample static solve (``python benchmarks/bench_tracker.py [N]``;
``--interleave REF [ROUNDS]``: the tracker's throughput against the revision ``REF``, the two trees'
processes alternating so that both see the same load).

Default robot, truth from the modal model (smooth motion), 50 Hz, N steps (default 2000).
Printed side by side, measured in one run (best of 3 runs each, CPU time of this process):

* one ``Tracker.update`` per step with the strings of both segments and the joints message
  (the encoders and, as on the default robot's joints topic, the actuation tendons): updates per
  second with the tip pose only, and with the tip covariance;
* one message at a time, as a ROS node sees them (the strings and the joints messages as
  separate updates), with the tip covariance after every message: updates per second;
* the static solve's samples per second, and each method's tip-position RMS error;
* encoders only (no tendons): each segment's 4 strings leave one of its 5 modes unobservable
  (``iscr-fusion analyze``) and the EKF's random walk lets it drift;
* the measurement update alone, on the stacked model of the same messages (both segments'
  strings and the joints message, 19 readings, 15 states), side by side, alternating batches:
  filterpy's ``ExtendedKalmanFilter.update`` as the tracker calls it (``Tracker._filterpy_update``,
  with its NIS and the symmetrised covariance) against the hand-written Joseph update the tracker ran before issue 20
  (:func:`~iscr_fusion.estimation.kalman.joseph_update`, one Cholesky solve), and their ratio.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit, row

ROOT = Path(__file__).resolve().parents[1]


def measure(n: int = 2000) -> list[dict]:
    from iscr_fusion.estimation.static import solve_shape
    from iscr_fusion.estimation.tracker import Tracker
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    sim = simulate(robot, duration=(n - 1) / 50.0, rate=50.0, seed=1)
    enc = {j.name for j in robot.joints}
    all_steps = [(t, d, dict(dj)) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]
    enc_steps = [(t, d, {k: v for k, v in dj.items() if k in enc}) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]
    truth = sim.truth_tip[:, :3, 3]
    clock = time.process_time

    def rms(err: list) -> float:
        return float(np.sqrt(np.mean(np.sum((np.array(err) - truth) ** 2, axis=1))))

    def run(steps: list, mode: str) -> tuple[float, float]:
        tr = Tracker(robot)
        err = []
        updates = 0
        t0 = clock()
        for (t, s, j) in steps:
            if mode == "messages":
                tr.update(t, strings=s).tip_cov
                est = tr.update(t, joints=j)
                est.tip_cov
                updates += 2
            else:
                est = tr.update(t, strings=s, joints=j)
                if mode == "cov":
                    est.tip_cov
                updates += 1
            err.append(est.tip[:3, 3])
        return updates / (clock() - t0), rms(err)

    def static(steps: list) -> tuple[float, float]:
        x = None
        err = []
        t0 = clock()
        for (t, s, j) in steps:
            sol = solve_shape(robot, {**s, **j}, prior=True, x0=x)
            x = sol.mean
            err.append(robot.tip(x)[:3, 3])
        return len(steps) / (clock() - t0), rms(err)

    def best(fn, *a) -> tuple[float, float]:
        return max((fn(*a) for _ in range(3)), key=lambda r: r[0])  # best of 3: the machine is shared

    fp, hw = update_forms(robot, sim)
    tip = best(run, all_steps, "tip")
    cov = best(run, all_steps, "cov")
    msg = best(run, all_steps, "messages")
    sta = best(static, all_steps)
    enc_cov = best(run, enc_steps, "cov")
    enc_sta = best(static, enc_steps)
    g = "EKF"
    return [
        row("ekf.tip", g, "Tracker.update (strings of both segments + joints), tip pose, no tip covariance",
            tip[0], "upd/s", ">= 5000", f"tip RMS {tip[1] * 1e3:.2f} mm"),
        row("ekf.cov", g, "  the same + tip covariance", cov[0], "upd/s", ">= 2500"),
        row("ekf.msg", g, "one message at a time (strings, joints separate) + tip covariance each",
            msg[0], "upd/s", ">= 3000"),
        row("ekf.static", g, "static solve per sample (seed baseline)", sta[0], "smp/s", None,
            f"tip RMS {sta[1] * 1e3:.2f} mm"),
        row("ekf.enc_cov", g, "encoders only: EKF + tip covariance", enc_cov[0], "upd/s", None,
            f"tip RMS {enc_cov[1] * 1e3:.2f} mm"),
        row("ekf.enc_static", g, "encoders only: static solve per sample", enc_sta[0], "smp/s", None,
            f"tip RMS {enc_sta[1] * 1e3:.2f} mm"),
        row("ekf.update_filterpy", g, "measurement update alone: filterpy ExtendedKalmanFilter.update (+ NIS)",
            fp, "upd/s"),
        row("ekf.update_joseph", g, "  the same: the hand-written Joseph update (kalman.joseph_update)", hw, "upd/s"),
        row("ekf.update_ratio", g, "  filterpy / hand-written (updates per second)", fp / hw if fp and hw else None,
            "x"),
    ]


def update_forms(robot, sim, batches: int = 15) -> tuple[float | None, float | None]:
    """Updates per second of filterpy's update and of the hand-written Joseph update on the same
    inputs: the stacked model of 200 messages of the recording, evaluated at the tracker's priors
    (best batch of each, the two alternating so that both see the same load).  None on a tree
    without the Kalman module (a ``--baseline`` before issue 20)."""
    from filterpy.kalman import ExtendedKalmanFilter
    try:
        from iscr_fusion.estimation.kalman import innovation_covariance, joseph_update
    except ImportError:
        return None, None
    from iscr_fusion.estimation.propagate import symmetrize
    from iscr_fusion.estimation.tracker import Tracker
    tr = Tracker(robot)
    cases = []
    for (t, s), (_, j) in list(zip(sim.strings, sim.joints))[:200]:
        tr.predict(t)
        x, P = tr.ekf.x.copy(), tr.ekf.P.copy()
        groups = tr.suite.split({**s, **j}).groups
        stack = tr.suite.stacked(groups)
        h, H = stack.evaluate(x)
        z = np.concatenate([g[2] for g in groups])
        r = stack.sigma ** 2
        cases.append((x, P, z, h, H, r, np.diag(r), innovation_covariance(P, H, r)[1]))
        tr.update(t, strings=s, joints=j)
    ekf = tr.ekf
    assert isinstance(ekf, ExtendedKalmanFilter)

    def filterpy_pass() -> None:  # what Tracker.update does around filterpy's update
        for x, P, z, h, H, r, R, S in cases:
            ekf.x, ekf.P = x, P
            tr._filterpy_update(z, H, h, R, len(r) * float(np.trace(S)) / float(r.min()))
            float(ekf.y @ ekf.SI @ ekf.y)
            symmetrize(ekf.P)

    def joseph_pass() -> None:
        for x, P, z, h, H, r, _, S in cases:
            joseph_update(x, P, H, r, z - h, S)

    best_fp = best_hw = float("inf")
    for _ in range(batches):
        for fn in (filterpy_pass, joseph_pass):
            t0 = time.perf_counter()
            fn()
            dt = time.perf_counter() - t0
            if fn is filterpy_pass:
                best_fp = min(best_fp, dt)
            else:
                best_hw = min(best_hw, dt)
    return len(cases) / best_fp, len(cases) / best_hw


def throughput(n: int = 1000) -> dict[str, float]:
    """``Tracker.update`` per second on this tree (best of 3 passes of ``n`` steps, CPU time): both
    segments' strings with the joints in one update, one message at a time, and one message at a
    time through ``Tracker.fuse`` (with the health check, as the online session runs it)."""
    from iscr_fusion.estimation.tracker import Tracker
    from iscr_fusion.estimation.types import Measurement
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROOT / "datasets" / "robots" / "iscr.yaml")
    sim = simulate(robot, duration=(n - 1) / 50.0, rate=50.0, seed=1)
    steps = [(t, d, dict(dj)) for (t, d), (_, dj) in zip(sim.strings, sim.joints)]

    def one(mode: str) -> float:
        tr = Tracker(robot)
        k = 0
        t0 = time.process_time()
        for t, s, j in steps:
            if mode == "fuse":
                tr.fuse(Measurement(t, "strings", s))
                tr.fuse(Measurement(t, "joints", j))
                k += 2
            elif mode == "messages":
                tr.update(t, strings=s)
                tr.update(t, joints=j)
                k += 2
            else:
                tr.update(t, strings=s, joints=j)
                k += 1
        return k / (time.process_time() - t0)
    return {m: max(one(m) for _ in range(3)) for m in ("together", "messages", "fuse")}


def interleaved(ref: str, rounds: int = 4) -> None:
    """This tree against the git revision ``ref`` (extracted with ``git archive``), their processes
    alternating ``rounds`` times, so that both see the same load: best updates per second of each."""
    import json
    import os
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        best: dict[str, dict[str, float]] = {"this": {}, ref: {}}
        for _ in range(rounds):
            for name, tree in (("this", ROOT), (ref, base)):
                out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--throughput"], cwd=tree,
                                     env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                                     check=True).stdout
                for k, v in json.loads(out.strip().splitlines()[-1]).items():
                    best[name][k] = max(best[name].get(k, 0.0), v)
    print(f"Tracker.update per second, this tree against {ref}, {rounds} alternations (best of each):")
    for k in best["this"]:
        print(f"  {k:9s} {best['this'][k]:8.0f} {best[ref][k]:8.0f}  {best['this'][k] / best[ref][k]:.2f}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if "--throughput" in sys.argv:  # one process of --interleave (its tree on PYTHONPATH)
        import json
        print(json.dumps(throughput()))
    elif "--interleave" in sys.argv:
        interleaved(args[0] if args else "HEAD", int(args[1]) if len(args) > 1 else 4)
    else:
        emit(measure(int(args[0]) if args else 2000), "EKF on the default robot (best of 3, CPU time)")
