"""The fixed-lag smoother beside the EKF (``--lag S``): its cost and latency against the EKF alone,
side by side in one run (``python benchmarks/bench_lag.py [--no-ros] [SECONDS]``).

Part 1, in process (no DDS): one :class:`~iscr_fusion.estimation.online.OnlineSession` per setting
replays a simulated recording of the default robot at 100 and 200 Hz (a strings and a joints
message per tick); per tick, the CPU time of the EKF (``feed``) and of the smoother
(``smoothed``), and the smoother's cost in the last third of the recording over that in the
middle third (after the window has filled: it must not grow).  The same smoothing problem is also
run through gtsam's ``BatchFixedLagSmoother`` (the same factors and initial values, one
``update`` per state) for the speed comparison the issue asks for, and its estimates compared with
the incremental smoother's (the batch smoother's Python binding has no ``marginalCovariance``: it
is timed without the marginals, which favours it).

Part 2, over DDS (unless ``--no-ros``): ``iscr-fusion ros`` alone and with ``--lag 0.1 / 0.2 / 0.5``,
each in its own process, fed at 100 and 200 Hz from here (as ``bench_ros.py``); from its
``/diagnostics``: the EKF's latency (strings arrival -> estimate published; median, p99), the
smoothed stream's (arrival of the message after which a state left the window -> its smoothed
estimate published), how far behind the newest stamp the smoothed stamps are, the window at
the end (shortened when the smoother could not keep up) and the node's CPU per tick.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "datasets" / "robots" / "iscr.yaml"
LAGS = (0.1, 0.2, 0.5)
RATES = (100.0, 200.0)


def ticks(rate: float, seconds: float, seed: int = 2) -> list:
    from iscr_fusion.estimation.types import Measurement, sorted_by_time
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROBOT)
    sim = simulate(robot, duration=seconds, rate=rate, seed=seed)
    return sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                          + [Measurement(t, "joints", d) for t, d in sim.joints])


def in_process(seconds: float) -> None:
    from iscr_fusion.estimation.online import OnlineSession
    from iscr_fusion.estimation.smoother import FixedLagSmoother
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOT)
    print(f"\nin process: default robot, {seconds:g} s per rate, CPU per tick (a strings and a joints message)")
    print(f"{'rate':>5} | {'lag [s]':>7} | {'EKF [ms]':>8} | {'smoother [ms]':>13} | {'last/middle 3rd':>16} | "
          f"{'budget [ms]':>11} | {'fits in a tick':>14}")
    for rate in RATES:
        ms = ticks(rate, seconds)
        for lag in (None, *LAGS):
            sm = FixedLagSmoother(robot, lag) if lag is not None else None
            s = OnlineSession(robot, keep=False, smoother=sm)
            ekf_t: list[float] = []
            sm_t: list[float] = []
            for m in ms:
                c0 = time.process_time()
                s.feed(m)
                c1 = time.process_time()
                s.smoothed()
                c2 = time.process_time()
                ekf_t.append(c1 - c0)
                sm_t.append(c2 - c1)
            s.flush()
            s.end_smoothing()
            ekf = 2e3 * sum(ekf_t) / len(ms)
            smo = 2e3 * sum(sm_t) / len(ms)
            third = len(sm_t) // 3
            growth = (sum(sm_t[-third:]) / max(sum(sm_t[third:2 * third]), 1e-12)) if lag is not None else float("nan")
            per_tick = 1e3 / rate
            fits = "-" if lag is None else ("yes" if ekf + smo < per_tick else "NO")
            print(f"{rate:5.0f} | {'EKF alone' if lag is None else f'{lag:7g}':>7} | {ekf:8.3f} | "
                  f"{'' if lag is None else f'{smo:13.3f}':>13} | {'' if lag is None else f'{growth:16.2f}':>16} | "
                  f"{per_tick:11.2f} | {fits:>14}")


def batch_against_incremental(seconds: float) -> None:
    """gtsam's BatchFixedLagSmoother against the IncrementalFixedLagSmoother on the same factors."""
    import gtsam

    from iscr_fusion.estimation.batch_graph import X
    from iscr_fusion.estimation.online import OnlineSession
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.types import attach_nearest
    from iscr_fusion.kinematics.robot import Robot
    robot = Robot.from_yaml(ROBOT)
    from iscr_fusion.estimation.smoother import RELINEARIZE_SKIP
    print("\ngtsam's fixed-lag smoothers on the same factors and initial values (the EKF's), one update per state, "
          f"100 Hz, {min(seconds, 2.0):g} s: ISAM2 relinearisation checked every {RELINEARIZE_SKIP} updates (the "
          "smoother's), every update (before), and the batch smoother (LM over the window at each update)")
    print(f"{'rate':>5} | {'lag [s]':>7} | {f'incr. skip {RELINEARIZE_SKIP} [ms]':>18} | {'incr. skip 1 [ms]':>17} | "
          f"{'batch [ms]':>10} | {'batch / incr.':>13} | {'max |diff| to batch':>19} | {'(skip 1)':>8}")
    for rate in RATES[:1]:
        ms = ticks(rate, min(seconds, 2.0))
        for lag in LAGS:
            # the states, their readings and the EKF's initial values, as the session builds them
            ekf = OnlineSession(robot, keep=False)
            init: dict[int, np.ndarray] = {}
            for e in ekf.run(ms):
                init[e.t_ns] = e.mean
            strings = [m for m in ms if m.kind == "strings"]
            times = [m.t_ns for m in strings]
            attached: list[list[dict[str, float]]] = [[m.readings] for m in strings]
            attach_nearest(times, (m for m in ms if m.kind == "joints"), attached)
            cfg = Smoother(robot)
            graphs = []
            for k in range(len(times)):
                g = gtsam.NonlinearFactorGraph()
                for f in cfg.state_factors(k, times, attached[k])[0]:
                    g.add(f)
                graphs.append(g)
            results = {}
            for name in ("incremental", "skip1", "batch"):
                if name != "batch":
                    prm = gtsam.ISAM2Params()
                    prm.setRelinearizeThreshold(1e-3)
                    prm.relinearizeSkip = RELINEARIZE_SKIP if name == "incremental" else 1
                    fls = gtsam.IncrementalFixedLagSmoother(lag, prm)
                else:
                    fls = gtsam.BatchFixedLagSmoother(lag)
                out = {}
                live: list[int] = []
                c0 = time.process_time()
                for k, t in enumerate(times):
                    tk = (t - times[0]) * 1e-9
                    while live and (times[live[0]] - times[0]) * 1e-9 < tk - lag:
                        j = live.pop(0)
                        out[j] = (np.asarray(fls.calculateEstimateVector(X(j))),
                                  fls.marginalCovariance(X(j)) if name != "batch" else None)
                    v = gtsam.Values()
                    v.insert(X(k), np.asarray(init.get(t), dtype=float))
                    fls.update(graphs[k], v, {X(k): tk})
                    live.append(k)
                results[name] = (1e3 * (time.process_time() - c0) / len(times), out)
            inc, one, bat = results["incremental"], results["skip1"], results["batch"]

            def diff(a: tuple, b: tuple = bat) -> float:
                common = sorted(set(a[1]) & set(b[1]))
                return max(float(np.abs(a[1][j][0] - b[1][j][0]).max()) for j in common) if common else float("nan")
            print(f"{rate:5.0f} | {lag:7g} | {inc[0]:18.3f} | {one[0]:17.3f} | {bat[0]:10.3f} | "
                  f"{bat[0] / inc[0]:13.2f} | {diff(inc):19.2e} | {diff(one):8.2e}")


def over_dds(seconds: float) -> None:
    os.environ.update(ROS_DOMAIN_ID=str(20 + os.getpid() % 80), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate
    robot = Robot.from_yaml(ROBOT)
    sim = simulate(robot, duration=10.0, rate=100.0, seed=2)
    tk = [(s, j) for (_, s), (_, j) in zip(sim.strings, sim.joints)]
    print(f"\nover DDS: iscr-fusion ros (markers capped at 30/s), {seconds:g} s per rate; latencies from the node's "
          "/diagnostics (last 200 estimates); behind: newest stamp - smoothed stamp")
    print(f"{'rate':>5} | {'lag [s]':>9} | {'EKF med/p99 [ms]':>16} | {'smoothed med/p99 [ms]':>21} | "
          f"{'behind [s]':>10} | {'window end':>10} | {'CPU/tick [ms]':>13} | {'EKF back':>9} | {'smoothed back':>13}")
    for lag in (None, *LAGS):
        one_node(robot, tk, lag, seconds)


def one_node(robot: Any, tk: list, lag: float | None, seconds: float) -> None:
    """One node (``--lag lag``, or the EKF alone) fed at every rate of :data:`RATES`."""
    import rclpy
    from bench_ros import wait_line
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    extra = ["--lag", str(lag)] if lag is not None else []
    node_proc = subprocess.Popen([sys.executable, "-m", "iscr_fusion", "ros", "--robot", str(ROBOT),
                                  "--diagnostics-period", "0.25", *extra],
                                 stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    try:
        wait_line(node_proc, "ready: node")
        ctx = Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("iscr_bench_lag", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        pub_s = node.create_publisher(JointState, robot.topics["strings"], qos)
        pub_j = node.create_publisher(JointState, robot.topics["joints"], qos)
        got: list[int] = []
        got_s: list[int] = []
        diags: list[dict[str, str]] = []
        subs = [node.create_subscription(PoseWithCovarianceStamped, "/iscr/estimate/tip",
                                         lambda m: got.append(1), qos),
                node.create_subscription(DiagnosticArray, "/diagnostics",
                                         lambda m: diags.append({v.key: v.value for v in m.status[0].values}), qos)]
        if lag is not None:
            subs.append(node.create_subscription(PoseWithCovarianceStamped, "/iscr/estimate/smoothed/tip",
                                                 lambda m: got_s.append(1), qos))
        while any(s.get_publisher_count() == 0 for s in subs) or pub_s.get_subscription_count() == 0 or \
                pub_j.get_subscription_count() == 0:
            ex.spin_once(timeout_sec=0.05)

        def stage(rate: float, n: int) -> None:
            got.clear()
            got_s.clear()
            period = 1.0 / rate
            t_next = time.perf_counter()
            for k in range(n):
                s, j = tk[k % len(tk)]
                stamp = time.time_ns()
                for pub, d in ((pub_s, s), (pub_j, j)):
                    m = JointState(name=list(d), position=[float(v) for v in d.values()])
                    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
                    pub.publish(m)
                t_next += period
                while (left := t_next - time.perf_counter()) > 0:
                    ex.spin_once(timeout_sec=left)
            deadline = time.perf_counter() + 5.0 + 0.01 * n
            while len(got) < n and time.perf_counter() < deadline:
                ex.spin_once(timeout_sec=0.05)
            mark = len(diags)
            while len(diags) < mark + 2:
                ex.spin_once(timeout_sec=0.05)

        stage(50.0, 100)  # warm-up
        for rate in RATES:
            n = int(round(seconds * rate))
            cpu0 = float(diags[-1]["cpu_s"])
            stage(rate, n)
            d = diags[-1]
            cpu = (float(d["cpu_s"]) - cpu0) / n * 1e3
            sm = (f"{float(d['smoothed_latency_median_ms']):8.2f} / {float(d['smoothed_latency_p99_ms']):8.2f}"
                  if "smoothed_latency_median_ms" in d else "")
            behind = d.get("smoothed_behind_median_s", "")
            window = d.get("lag_window_s", "")
            print(f"{rate:5.0f} | {'EKF alone' if lag is None else f'{lag:g}':>9} | "
                  f"{float(d['latency_median_ms']):6.2f} / {float(d['latency_p99_ms']):6.2f} | {sm:>21} | "
                  f"{behind:>10} | {window:>10} | {cpu:13.2f} | {len(got):4d}/{n:<4d} | "
                  f"{'' if lag is None else f'{len(got_s):6d}/{n:<6d}':>13}")
        node.destroy_node()
        ctx.try_shutdown()
    finally:
        node_proc.send_signal(signal.SIGINT)
        try:
            _, err = node_proc.communicate(timeout=60)
            last = [line for line in err.decode(errors="replace").splitlines() if "stopped:" in line]
            print("  " + (last[-1] if last else "the node printed no summary"))
        except subprocess.TimeoutExpired:
            node_proc.kill()


def main(argv: list[str]) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    ros = "--no-ros" not in argv
    rest = [a for a in argv if a != "--no-ros"]
    seconds = float(rest[0]) if rest else 4.0
    in_process(seconds)
    batch_against_incremental(seconds)
    if ros:
        over_dds(seconds)


if __name__ == "__main__":
    main(sys.argv[1:])
