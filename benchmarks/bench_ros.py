"""Latency and sustained rate of the live node (``python benchmarks/bench_ros.py [RATE ...]``).

``iscr-fusion ros`` runs on the default robot (tip covariance and markers) in its own process,
twice: with the default marker cap (at most 30 arrays a second, as RViz draws) and with markers
for every estimate (``--marker-rate 0``).  This process publishes its sensor topics over DDS
(localhost, a ROS_DOMAIN_ID of its own): at each tick a strings message with every string and a
joints message with the encoders and tendons, both stamped with the wall clock, readings of a
simulated motion; ``RATE`` ticks per second (default 50, 100, 150, 200, 300), ``SECONDS`` each
(default 4).  Printed per rate, measured in one run:

* node: latency from a strings message's arrival in the node to the publication of its estimate
  (median, p99 over the last 200 estimates, from the node's ``/diagnostics``);
* end to end: from the stamp (publication here) to the tip estimate's arrival back here, through
  DDS twice (median, p99 over every estimate of the rate);
* the node's CPU time per estimate (a strings and a joints message, DDS threads included);
* estimates received / strings sent, late messages, whether the rate is sustained: every estimate
  came back, none late, and the end-to-end p99 stayed under 4 tick periods + 20 ms (no queue built up).

``--readme`` also writes the figures as one Markdown table into ``benchmarks/README.md`` (between
its ``bench-ros`` markers, headed by the machine and the load), which ``benchmarks/readme.py``
copies into the top-level README (``make bench`` does both).

``BENCH_PROFILE=FILE`` runs the node under cProfile (its statistics go to FILE).
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "datasets" / "robots" / "iscr.yaml"
BEGIN, END = "<!-- bench-ros:begin -->", "<!-- bench-ros:end -->"
"""Where ``--readme`` writes the table in ``benchmarks/README.md``."""
HEADER = ("| markers | rate [Hz] | node median [ms] | node p99 [ms] | end to end median [ms] | end to end p99 [ms] | "
          "estimates / sent | late | node CPU / estimate [ms] | sustained |")
"""The header of the Markdown table (node: strings arrival to estimate published; end to end: stamp to
the tip estimate back in this process)."""


def wait_line(p: subprocess.Popen, text: str, timeout: float = 60.0) -> str:
    """Read ``p``'s stderr until a line contains ``text``."""
    buf = b""
    deadline = time.monotonic() + timeout
    fd = p.stderr.fileno()
    while time.monotonic() < deadline:
        if select.select([fd], [], [], 0.1)[0]:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                if text in line:
                    return line
    raise SystemExit(f"the node did not print {text!r}: {buf.decode(errors='replace')}")


def main(rates: list[float], seconds: float = 4.0) -> list[str]:
    """Both marker settings at every rate; returns the Markdown rows of :data:`HEADER`."""
    rows: list[str] = []
    for extra in ([], ["--marker-rate", "0"]):
        rows += run(rates, seconds, extra)
    return rows


def markdown(rates: list[float], rows: list[str], where: str) -> str:
    """The table under a line saying how and where (``where``: :func:`readme.machine`) it was measured."""
    how = " ".join(f"{r:g}" for r in rates)
    return (f"Measured with `benchmarks/bench_ros.py --readme {how}` on {where}.\n\n"
            + "\n".join([HEADER, "|---|" + "---:|" * (HEADER.count("|") - 2), *rows]))


def run(rates: list[float], seconds: float, extra: list[str]) -> list[str]:
    os.environ.update(ROS_DOMAIN_ID=str(20 + os.getpid() % 80), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")  # the publisher here, as the node
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.simulation.simulate import simulate

    robot = Robot.from_yaml(ROBOT)
    sim = simulate(robot, duration=10.0, rate=100.0, seed=2)
    ticks = [(s, j) for (_, s), (_, j) in zip(sim.strings, sim.joints)]
    prof = ["-m", "cProfile", "-o", os.environ["BENCH_PROFILE"]] if os.environ.get("BENCH_PROFILE") else []
    node_proc = subprocess.Popen([sys.executable, *prof, "-m", "iscr_fusion", "ros", "--robot", str(ROBOT),
                                  "--diagnostics-period", "0.25", *extra],
                                 stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    try:
        wait_line(node_proc, "ready: node")
        ctx = Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("iscr_bench", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        pub_s = node.create_publisher(JointState, robot.topics["strings"], qos)
        pub_j = node.create_publisher(JointState, robot.topics["joints"], qos)
        got: list[tuple[int, int]] = []  # (stamp, arrival) [ns]
        diags: list[dict[str, str]] = []
        subs = [node.create_subscription(PoseWithCovarianceStamped, "/iscr/estimate/tip",
                                         lambda m: got.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                               time.time_ns())), qos),
                node.create_subscription(DiagnosticArray, "/diagnostics",
                                         lambda m: diags.append({v.key: v.value for v in m.status[0].values}), qos)]
        while any(s.get_publisher_count() == 0 for s in subs) or pub_s.get_subscription_count() == 0 or \
                pub_j.get_subscription_count() == 0:
            ex.spin_once(timeout_sec=0.05)

        def stage(rate: float, n: int) -> list[tuple[int, int]]:
            got.clear()
            period = 1.0 / rate
            t_next = time.perf_counter()
            for k in range(n):
                s, j = ticks[k % len(ticks)]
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
            while len(diags) < mark + 2:  # a report made after the last estimate
                ex.spin_once(timeout_sec=0.05)
            return list(got)

        stage(50.0, 100)  # warm-up (discovery, first-call costs), not reported
        markers = "markers with every estimate" if extra else "markers at most 30 a second"
        print(f"\niscr-fusion ros {' '.join(extra)}: default robot, tip covariance, {markers}; {seconds:g} s per rate; "
              f"node: strings arrival -> estimate published; end to end: stamp -> tip estimate back here")
        print(f"{'rate [Hz]':>9} | {'node median':>11} | {'node p99':>8} | {'e2e median':>10} | {'e2e p99':>8} | "
              f"{'estimates':>9} | {'late':>4} | {'CPU/estimate':>12} | sustained")
        late0 = int(diags[-1]["late"])
        rows = []
        for rate in rates:
            n = int(round(seconds * rate))
            cpu0 = float(diags[-1]["cpu_s"])
            back = stage(rate, n)
            d = diags[-1]
            cpu = (float(d["cpu_s"]) - cpu0) / n * 1e3
            late = int(d["late"]) - late0
            late0 = int(d["late"])
            e2e = np.array([a - s for s, a in back], dtype=float) / 1e6
            med, p99 = (np.median(e2e), np.percentile(e2e, 99)) if len(e2e) else (np.nan, np.nan)
            ok = len(back) == n and late == 0 and p99 < 4e3 / rate + 20.0
            print(f"{rate:9.0f} | {float(d['latency_median_ms']):8.2f} ms | {float(d['latency_p99_ms']):5.2f} ms | "
                  f"{med:7.2f} ms | {p99:5.2f} ms | {len(back):4d}/{n:<4d} | {late:4d} | "
                  f"{cpu:9.2f} ms | {'yes' if ok else 'NO'}")
            rows.append(f"| {'every estimate' if extra else 'at most 30 Hz'} | {rate:.0f} | "
                        f"{float(d['latency_median_ms']):.2f} | {float(d['latency_p99_ms']):.2f} | {med:.2f} | "
                        f"{p99:.2f} | {len(back)} / {n} | {late} | {cpu:.2f} | {'yes' if ok else 'no'} |")
        node.destroy_node()
        ctx.try_shutdown()
    finally:
        node_proc.send_signal(signal.SIGINT)
        try:
            _, err = node_proc.communicate(timeout=30)
            last = [line for line in err.decode(errors="replace").splitlines() if "stopped:" in line]
            print(last[-1] if last else "the node printed no summary")
        except subprocess.TimeoutExpired:
            node_proc.kill()
    return rows


if __name__ == "__main__":
    from readme import machine, write_bench_block
    rates = [float(a) for a in sys.argv[1:] if a != "--readme"] or [50.0, 100.0, 150.0, 200.0, 300.0]
    where = machine()
    rows = main(rates)
    if "--readme" in sys.argv[1:]:
        path = write_bench_block(BEGIN, END, markdown(rates, rows, where),
                                 "The ROS node over real DDS (`bench_ros.py --readme`, run by `make bench`)")
        print(f"wrote {path}", file=sys.stderr)
