"""Helper processes of the ROS tests (run with ``python rostool.py MODE ...``), each its own DDS participant.

``record OUT.json [--expect N] [--timeout S] [--smoothed]``: subscribes to every output of ``iscr-fusion ros``
(with ``--smoothed`` also the fixed-lag smoother's ``/iscr/estimate/smoothed/*``, each tip recorded with
the newest EKF tip stamp received before it, and N smoothed tips awaited too),
prints ``recorder ready`` once each subscription has matched the node's publisher, and writes what
it received to OUT.json (then prints ``recorder done``) when it has N tip estimates and a
``/diagnostics`` report of N estimates, or on SIGINT/SIGTERM.

``bad [--robot R.yaml]``: publishes a ``std_msgs/String`` on the strings topic, then on the sensor
topics a malformed message, messages with NaN and inf, a glitch the gate rejects, one stamped
2^31 - 1 s and good messages; prints ``bad done`` and keeps the String publisher alive until stdin closes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time

import rclpy
import yaml
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
T0 = 1_700_000_000


def ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose(p) -> list[float]:
    return [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
            p.orientation.w]


def start(name: str):
    os.environ.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")  # as the node and ros-play do
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return ctx, node, ex


def record(args) -> int:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
    from std_msgs.msg import Float64MultiArray, String
    from visualization_msgs.msg import MarkerArray
    ctx, node, ex = start("iscr_test_recorder")
    out = {"tip": [], "backbone": [], "state": [], "markers": [], "diagnostics": [], "robot_description": []}
    stop = {"now": False}
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.update(now=True))

    def on_tip(m):
        out["tip"].append({"t": ns(m.header.stamp), "frame": m.header.frame_id, "pose": pose(m.pose.pose),
                           "cov": list(m.pose.covariance)})

    def on_backbone(m):
        out["backbone"].append({"t": ns(m.header.stamp), "frame": m.header.frame_id,
                                "poses": [pose(p) for p in m.poses]})

    def on_state(m):
        out["state"].append({"labels": [d.label for d in m.layout.dim], "sizes": [d.size for d in m.layout.dim],
                             "data": list(m.data)})

    def on_markers(m):
        out["markers"].append([{"ns": k.ns, "id": k.id, "type": k.type, "action": k.action, "frame": k.header.frame_id,
                                "t": ns(k.header.stamp), "points": len(k.points), "text": k.text,
                                "scale": [k.scale.x, k.scale.y, k.scale.z], "pose": pose(k.pose)}
                               for k in m.markers])

    def on_diagnostics(m):
        out["diagnostics"].append([{"name": s.name, "level": s.level[0], "message": s.message,
                                    "hardware_id": s.hardware_id, "values": {v.key: v.value for v in s.values}}
                                   for s in m.status])

    def on_smoothed_tip(m):
        out["smoothed_tip"].append({"t": ns(m.header.stamp), "frame": m.header.frame_id, "pose": pose(m.pose.pose),
                                    "cov": list(m.pose.covariance),
                                    "newest": out["tip"][-1]["t"] if out["tip"] else None})

    def on_smoothed_state(m):
        out["smoothed_state"].append({"labels": [d.label for d in m.layout.dim], "data": list(m.data)})

    def on_smoothed_markers(m):
        out["smoothed_markers"].append([{"ns": k.ns, "t": ns(k.header.stamp), "points": len(k.points)}
                                        for k in m.markers])

    smoothed = []
    if args.smoothed:
        out.update(smoothed_tip=[], smoothed_state=[], smoothed_markers=[])
        smoothed = [node.create_subscription(PoseWithCovarianceStamped, "/iscr/estimate/smoothed/tip", on_smoothed_tip,
                                             KEEP_ALL),
                    node.create_subscription(Float64MultiArray, "/iscr/estimate/smoothed/state", on_smoothed_state,
                                             KEEP_ALL),
                    node.create_subscription(MarkerArray, "/iscr/estimate/smoothed/markers", on_smoothed_markers,
                                             KEEP_ALL)]
    subs = smoothed + [node.create_subscription(PoseWithCovarianceStamped, "/iscr/estimate/tip", on_tip, KEEP_ALL),
            node.create_subscription(PoseArray, "/iscr/estimate/backbone", on_backbone, KEEP_ALL),
            node.create_subscription(Float64MultiArray, "/iscr/estimate/state", on_state, KEEP_ALL),
            node.create_subscription(MarkerArray, "/iscr/estimate/markers", on_markers, KEEP_ALL),
            node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, KEEP_ALL),
            node.create_subscription(String, "/robot_description",
                                     lambda m: out["robot_description"].append(m.data), LATCHED)]
    deadline = time.monotonic() + args.timeout
    while any(s.get_publisher_count() == 0 for s in subs) and time.monotonic() < deadline and not stop["now"]:
        ex.spin_once(timeout_sec=0.05)
    print("recorder ready" if all(s.get_publisher_count() for s in subs) else "recorder NOT matched", flush=True)

    def done() -> bool:
        if args.expect is None or not out["robot_description"] or \
                min(len(out[k]) for k in ("tip", "backbone", "state", "markers")) < args.expect:
            return False
        if args.smoothed and min(len(out[k]) for k in ("smoothed_tip", "smoothed_state")) < args.expect:
            return False
        return any(int(s["values"].get("estimates", -1)) >= args.expect for d in out["diagnostics"] for s in d)

    while not stop["now"] and not done() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    while True:  # take what DDS has delivered but not handed over yet
        before = sum(len(v) for v in out.values())
        ex.spin_once(timeout_sec=0.2)
        if sum(len(v) for v in out.values()) == before:
            break
    out["graph"] = {t: ty for t, ty in node.get_topic_names_and_types()}
    with open(args.out, "w") as f:
        json.dump(out, f)
    print("recorder done" if done() or args.expect is None else "recorder TIMEOUT", flush=True)
    node.destroy_node()
    ctx.try_shutdown()
    return 0


def bad(args) -> int:
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    d = yaml.safe_load(open(args.robot))
    strings = [p["name"] for e in d["chain"] if e["type"] == "continuum" for p in e.get("strings", [])]
    joints = [e["name"] for e in d["chain"] if e["type"] == "revolute"]
    from iscr_fusion.ros.play import fast_heartbeat
    with fast_heartbeat():  # messages a subscriber drops during discovery come again within 20 ms
        ctx, node, _ = start("iscr_test_bad_publisher")
        ctx2, node2, _ = start("iscr_test_wrong_type")  # another participant: one cannot have two types on a topic
    wrong = node2.create_publisher(String, "/iscr/strings", KEEP_ALL)
    ps = node.create_publisher(JointState, "/iscr/strings", KEEP_ALL)
    pj = node.create_publisher(JointState, "/joint_states", KEEP_ALL)
    deadline = time.monotonic() + 20
    while (ps.get_subscription_count() == 0 or pj.get_subscription_count() == 0) and time.monotonic() < deadline:
        time.sleep(0.01)

    def js(k: int, names, values, sec: int = T0) -> JointState:
        m = JointState(name=list(names), position=[float(v) for v in values])
        m.header.stamp.sec, m.header.stamp.nanosec = sec, k * 20_000_000
        return m

    n = len(strings)
    for i in range(3):
        wrong.publish(String(data="not a JointState"))
    sequence = [
        (ps, js(1, strings, [0.0] * (n - 1) + [0.0])),                  # good
        (pj, js(1, joints, [0.0] * len(joints))),
        (ps, js(2, strings, [0.0] * (n - 1))),                          # malformed: n names, n - 1 positions
        (ps, js(3, strings, [math.nan] * n)),                            # every reading NaN
        (ps, js(4, strings, [math.nan, math.inf] + [0.0] * (n - 2))),   # NaN and inf
        (ps, js(5, strings, [0.05] + [0.0] * (n - 1))),                  # a 500-sigma glitch: rejected
        (pj, js(5, joints, [0.0] * len(joints))),
        (ps, js(0, strings, [0.0] * n, sec=2**31 - 1)),                  # stamped 2^31 - 1 s: dropped
        (ps, js(6, strings, [0.0] * n)),                                 # good again
        (pj, js(6, joints, [0.0] * len(joints))),
    ]
    for pub, m in sequence:
        pub.publish(m)
    acked = [pub.wait_for_all_acked(Duration(seconds=10)) for pub in (ps, pj, wrong)]
    print(f"bad done (acknowledged: {acked})", flush=True)
    sys.stdin.read()
    for n, c in ((node, ctx), (node2, ctx2)):
        n.destroy_node()
        c.try_shutdown()
    return 0


def main() -> int:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="mode", required=True)
    r = sub.add_parser("record")
    r.add_argument("out")
    r.add_argument("--expect", type=int, default=None)
    r.add_argument("--timeout", type=float, default=60.0)
    r.add_argument("--smoothed", action="store_true")
    b = sub.add_parser("bad")
    b.add_argument("--robot", required=True)
    a = p.parse_args()
    return record(a) if a.mode == "record" else bad(a)


if __name__ == "__main__":
    raise SystemExit(main())
