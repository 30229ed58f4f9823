"""The live ROS 2 node behind ``iscr-fusion ros`` (``datasets/README.md`` section 8).

:class:`EstimatorNode` subscribes to the description's strings and joints topics
(``sensor_msgs/msg/JointState``), merges them in header-stamp order through a
:class:`~iscr_fusion.ros.reorder.ReorderBuffer` and fuses one message at a time through the
same online session as ``iscr-fusion track``
(:class:`~iscr_fusion.estimation.online.OnlineSession`: the same tracker, the same estimate rule --
the estimate of a strings message at ``t`` is the state after every message stamped ``t`` -- and,
as the node runs for hours, holding nothing).  Each estimate is published with that
stamp and the base frame on

* ``/iscr/estimate/tip`` (``PoseWithCovarianceStamped``), ``/iscr/estimate/backbone`` (``PoseArray``),
  ``/iscr/estimate/state`` (``Float64MultiArray``, :func:`~iscr_fusion.ros.messages.state_array`),
* ``/iscr/estimate/markers`` (``MarkerArray``, :mod:`iscr_fusion.ros.markers`),
* ``/tf`` (``tf2_msgs/TFMessage``) when ``tf2_msgs`` is importable (a system ROS 2),
* with ``lag`` > 0, a fixed-lag smoother over the last ``lag`` seconds runs beside the EKF on the
  same session (:class:`~iscr_fusion.estimation.smoother.FixedLagSmoother`), in a thread of its
  own (:class:`~iscr_fusion.estimation.online.SmoothingThread`; the callbacks that feed the EKF
  never wait for it): each state's smoothed estimate, stamped with its measurement time, about
  ``lag`` behind, on ``/iscr/estimate/smoothed/{tip,backbone,state}`` and (purple)
  ``/iscr/estimate/smoothed/markers``; when it cannot keep up its window is halved
  (:class:`~iscr_fusion.estimation.online.LagBudget`, reported on ``/diagnostics``),

and the node reports on ``/diagnostics`` (:mod:`iscr_fusion.ros.diagnostics`) and serves the URDF
on ``/robot_description`` (transient-local).  Bad messages are counted, never fatal.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import numpy as np

from ..conventions import EST_BACKBONE, EST_MARKERS, EST_STATE, EST_TIP, ROBOT_DESCRIPTION, SMOOTHED_TOPICS, TF
from ..estimation.clock import StampClock
from ..estimation.online import LagBudget, OnlineSession, SmoothedState, SmoothingThread
from ..estimation.tracker import TrackerParams, TrackEstimate
from ..estimation.types import Measurement
from ..kinematics.robot import Robot
from ..kinematics.urdf import FrameTree, urdf_xml
from .config import NodeConfig, declare_parameters
from .reorder import ReorderBuffer
from .runtime import (
    RosError,
    describe_qos,
    init,
    latched_qos,
    output_qos,
    require_rclpy,
    sensor_qos,
    tf_message_class,
)

NODE_NAME = "iscr_fusion"
MARKERS = EST_MARKERS
SMOOTHED_MARKERS = "/iscr/estimate/smoothed/markers"
DIAGNOSTICS = "/diagnostics"
SENSOR_TYPE = "sensor_msgs/msg/JointState"
POLL_S = 0.1
"""The spin loop wakes at least this often [s] (to notice Ctrl-C)."""
CLOSE_ACK_S = 1.0
"""At shutdown, the longest wait [s] per output topic for its subscribers' acknowledgements."""
JUMP_BACK_NS = 1_000_000_000
"""A message this much older [ns] than the last fused one starts a new recording (the tracker restarts)."""


def say(line: str) -> None:
    """One status line of the node on stderr."""
    sys.stderr.write(f"iscr-fusion ros: {line}\n")
    sys.stderr.flush()


class EstimatorNode:
    """The estimator on an rclpy node (see the module docstring).

    ``on_estimate`` is called with every published :class:`TrackEstimate` (e.g. a rerun viewer's
    ``log``); ``clock`` is the monotonic clock [s] of arrival times and deadlines.
    """

    def __init__(self, node: Any, robot: Robot, config: NodeConfig,
                 on_estimate: Callable[[TrackEstimate], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 on_smoothed: Callable[[SmoothedState], None] | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
        from rclpy.event_handler import SubscriptionEventCallbacks
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String
        from visualization_msgs.msg import MarkerArray

        from .diagnostics import Health
        from .markers import MarkerBuilder
        from .messages import EstimateMessages
        self.node = node
        self.robot = robot
        self.config = config
        self.on_estimate = on_estimate
        self.clock = clock
        self.on_smoothed = on_smoothed
        smoother = None
        if config.lag > 0:  # gtsam is imported only then
            from ..estimation.smoother import FixedLagSmoother
            smoother = FixedLagSmoother(robot, config.lag, config.motion, config.tendon_bias)
        self.session = OnlineSession(robot, TrackerParams(motion=config.motion, tendon_bias=config.tendon_bias,
                                                          gate=None if config.no_gating else config.gate,
                                                          iterations=config.iterations),
                                     keep=False, method="ekf (ros)", smoother=smoother,
                                     budget=LagBudget() if smoother is not None else None)
        self.names = list(self.session.tracker.layout.names)
        self.kinds = [k for k, used in (("strings", bool(robot.string_names)),
                                        ("joints", bool(robot.joint_names or robot.tendon_names))) if used]
        self.buffer = ReorderBuffer(self.kinds, config.reorder)
        self.stamps: StampClock[Measurement] = StampClock(lambda m: m.t_ns)
        self.health = Health()
        self.pending_arrival = 0.0
        self.last_arrival = 0.0
        self.callbacks = 0
        self.last_markers: float | None = None
        self.marked_rejected = False
        self.tree = FrameTree(robot, config.disks)
        self.messages = EstimateMessages(robot.base_frame, config.points_per_segment * len(robot.segments), self.names)
        self.markers = MarkerBuilder(robot, config.points_per_segment, config.sigma, robot.base_frame) \
            if config.markers else None
        out = output_qos(config.output_depth)
        self.pub_tip = node.create_publisher(PoseWithCovarianceStamped, EST_TIP, out)
        self.pub_backbone = node.create_publisher(PoseArray, EST_BACKBONE, out)
        self.pub_state = node.create_publisher(Float64MultiArray, EST_STATE, out)
        self.pub_markers = node.create_publisher(MarkerArray, MARKERS, out) if config.markers else None
        self.pub_diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS, output_qos(10))
        self.pub_description = node.create_publisher(String, ROBOT_DESCRIPTION, latched_qos())
        self.pub_description.publish(String(data=urdf_xml(robot, config.disks)))
        self.tf_class = tf_message_class()
        self.pub_tf = node.create_publisher(self.tf_class, TF, out) if self.tf_class is not None else None
        self.smoothed_out: tuple[Any, ...] | None = None
        self.smoothing: SmoothingThread | None = None
        if smoother is not None:
            from .markers import SmoothedMarkers
            self.smoothed_messages = EstimateMessages(robot.base_frame, config.points_per_segment * len(robot.segments),
                                                      self.names)
            self.smoothed_markers = SmoothedMarkers(config.points_per_segment * len(robot.segments), config.sigma,
                                                    robot.base_frame)
            self.smoothed_out = (node.create_publisher(PoseWithCovarianceStamped, SMOOTHED_TOPICS[EST_TIP], out),
                                 node.create_publisher(PoseArray, SMOOTHED_TOPICS[EST_BACKBONE], out),
                                 node.create_publisher(Float64MultiArray, SMOOTHED_TOPICS[EST_STATE], out),
                                 node.create_publisher(MarkerArray, SMOOTHED_MARKERS, out) if config.markers else None)
            self.last_smoothed_markers: float | None = None
            self.smoothing = SmoothingThread(self.session, self.publish_smoothed)
        qos = sensor_qos(config.qos_reliability, config.qos_depth)
        self.topics = {k: robot.topics[k] for k in self.kinds}
        self.subscriptions = [
            node.create_subscription(JointState, topic, self._callback(kind), qos, event_callbacks=
                                     SubscriptionEventCallbacks(incompatible_qos=self._incompatible(topic),
                                                                matched=self._matched(kind)))
            for kind, topic in self.topics.items()]
        self._warned: set[str] = set()
        self.timer = node.create_timer(config.diagnostics_period, self.report)

    # ------------------------------------------------------------------ input
    def _callback(self, kind: str) -> Callable[[Any], None]:
        def on_message(msg: Any) -> None:
            self.receive(kind, msg)
        return on_message

    def _matched(self, kind: str) -> Callable[[Any], None]:
        def on_event(status: Any) -> None:
            if status.current_count_change > 0:  # a new publisher: its first message may lag the other topic's
                self.buffer.expect(kind, self.clock())
        return on_event

    def _incompatible(self, topic: str) -> Callable[[Any], None]:
        def on_event(status: Any) -> None:
            self.warn_once(f"qos:{topic}", f"{topic}: a publisher's QoS is incompatible with this subscription "
                                           f"({describe_qos(self.config.qos_reliability, self.config.qos_depth)}); "
                                           f"its messages are not received (see --qos-reliability)")
        return on_event

    def warn_once(self, key: str, line: str) -> None:
        """Print ``line`` the first time ``key`` comes up."""
        if key not in self._warned:
            self._warned.add(key)
            say(f"warning: {line}")

    def receive(self, kind: str, msg: Any) -> None:
        """A sensor message arrived (the subscription callback); never raises."""
        from .messages import BadMessage, measurement
        arrival = self.last_arrival = self.clock()
        self.callbacks += 1
        self.health.counts["messages"] += 1
        try:
            m = measurement(msg, kind, self.node.get_clock().now().nanoseconds)
        except BadMessage as exc:
            self.health.counts["malformed"] += 1
            self.warn_once(f"malformed:{kind}", f"{self.topics[kind]}: malformed message ({exc}) ignored; "
                                                f"later ones are counted in /diagnostics")
            return
        try:
            for ok in self.stamps.offer(m, round(arrival * 1e9)):  # the session's clock: no message can stall it
                self.buffer.push(ok, arrival)
            self._count_stamps()
            self.service(arrival, timeouts=False)  # timeouts only once DDS has given everything (the spin loop)
        except Exception as exc:  # a failure must never stop the node: count it and restart the tracker
            self._failed(exc)

    def _count_stamps(self) -> None:
        before = self.health.counts["implausible_stamp"]
        self.health.counts.update(self.stamps.counts)
        if self.health.counts["implausible_stamp"] > before:
            self.warn_once("implausible", "a message stamped implausibly against the session's clock (more than "
                                          "1 s ahead or 10 s behind) was dropped; later ones are counted in "
                                          "/diagnostics")

    def _failed(self, exc: BaseException) -> None:
        self.health.counts["errors"] += 1
        self.session.restart()
        text = str(exc).strip().splitlines()
        say(f"error: update failed ({type(exc).__name__}: {text[0] if text else ''}); the tracker restarts "
            f"from the prior")

    def service(self, now: float, timeouts: bool = True) -> None:
        """Fuse every message the reorder buffer releases at ``now`` and publish a complete estimate
        (``timeouts``: also what has waited too long; only after every arrived message was pushed)."""
        for m, arrival in self.buffer.pop_ready(now, timeouts):
            self._fuse(m, arrival)
        t = self.session.pending_stamp
        if t is not None and (self.buffer.complete(t, now) or
                              (timeouts and self.buffer.timed_out(self.pending_arrival, now))):
            self.publish()
        if self.smoothed_out is not None and self.smoothing is not None:
            self.smoothing.notify()  # the smoother runs in its own thread: the EKF never waits for it
            if self.smoothing.failed is not None:
                exc, self.smoothing.failed = self.smoothing.failed, None
                self._failed(exc)

    def next_deadline(self, now: float) -> float | None:
        """The next time [s, ``clock``] something may be released or published without new input."""
        return self.buffer.next_deadline(now, self.pending_arrival if self.session.pending_stamp is not None else None)

    def _fuse(self, m: Measurement, arrival: float) -> None:
        session = self.session
        if session.pending_stamp not in (None, m.t_ns):
            self.publish()  # m has another stamp: the pending estimate is final, out before m is fused
        est = session.feed(m).estimate
        last = session.tracker.t_ns
        if est.refused and last is not None and last - m.t_ns > JUMP_BACK_NS:
            say(f"the stamps jumped back by {(last - m.t_ns) * 1e-9:.3f} s (a new recording?): the tracker restarts "
                f"from the prior")
            session.restart()
            self.buffer.restart(self.clock())
            self.health.counts["restarts"] += 1
            est = session.feed(m).estimate
        if est.refused:
            self.health.counts["late"] += 1
            self.warn_once("late", f"a {m.kind} message stamped {m.t_ns} ns came after a later one had been fused; "
                                   f"refused (late messages are counted in /diagnostics; see --reorder)")
        if not (np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.cov))):
            raise FloatingPointError("the state became non-finite")
        if est.nis is not None:
            self.health.add_nis(est.nis, est.nis_dof)
        if m.kind == "strings" and not est.refused:  # the session's pending estimate is now m's
            self.pending_arrival = arrival

    # ------------------------------------------------------------------ output
    def publish(self) -> None:
        """Publish the pending strings estimate (tip, backbone, state, markers, TF)."""
        from .messages import transforms
        est = self.session.flush()
        if est is None:
            return
        t = est.t_ns
        pps = self.config.points_per_segment
        frames = est.frames(pps)
        msgs = self.messages
        msgs.update(t, est.tip, est.tip_cov, frames, est.mean, est.cov)
        self.pub_tip.publish(msgs.tip)
        self.pub_backbone.publish(msgs.backbone)
        self.pub_state.publish(msgs.state)
        if self.pub_tf is not None and self.tf_class is not None:
            bb = frames if self.config.points_per_segment == self.tree.disks else \
                (est.frames(self.tree.disks) if est.strain else None)
            self.pub_tf.publish(self.tf_class(transforms=transforms(t, self.tree.edges,
                                                                    self.tree.transforms(est.q, bb))))
        self.health.counts["estimates"] += 1
        self.health.latency_s.append(self.clock() - self.pending_arrival)
        if self.pub_markers is not None and self.markers is not None and self._markers_due(est):
            frames, covs = est.backbone(pps)  # with position covariances (after the estimate: for the ellipsoids)
            self.pub_markers.publish(self.markers.build(est, frames, covs))
            self.health.marker_latency_s.append(self.clock() - self.pending_arrival)
        if self.on_estimate is not None:
            try:
                self.on_estimate(est)
            except Exception as exc:
                say(f"warning: the estimate callback failed ({type(exc).__name__}: {exc}); it is switched off")
                self.on_estimate = None

    def publish_smoothed(self, smoothed: list[SmoothedState], at_end: bool = False) -> None:
        """Publish the fixed-lag smoother's estimates (tip, backbone, state, markers at most at
        ``marker_rate``), each stamped with its measurement time (``at_end``: the states still in the
        window when the node stops, left out of the latency statistics)."""
        assert self.smoothed_out is not None
        pub_tip, pub_backbone, pub_state, pub_markers = self.smoothed_out
        pps = self.config.points_per_segment
        newest = self.session.tracker.t_ns
        h = self.health
        for s in smoothed:
            est = TrackEstimate(t_ns=s.t_ns, mean=s.mean, cov=s.cov, robot=self.robot,
                                n_q=self.session.tracker.layout.n_q, strain=self.session.tracker.strain)
            frames = est.frames(pps)
            msgs = self.smoothed_messages
            msgs.update(s.t_ns, est.tip, est.tip_cov, frames, s.mean, s.cov)
            pub_tip.publish(msgs.tip)
            pub_backbone.publish(msgs.backbone)
            pub_state.publish(msgs.state)
            h.counts["smoothed"] = h.counts.get("smoothed", 0) + 1
            if not at_end:
                h.smoothed_latency_s.append(self.clock() - self.last_arrival)
                if newest is not None:
                    h.smoothed_behind_s.append((newest - s.t_ns) * 1e-9)
            now = self.clock()
            rate = self.config.marker_rate
            if pub_markers is not None and (rate == 0 or self.last_smoothed_markers is None
                                            or now - self.last_smoothed_markers >= 1.0 / rate):
                self.last_smoothed_markers = now
                pub_markers.publish(self.smoothed_markers.build(s.t_ns, est.tip, est.tip_cov, frames))
            if self.on_smoothed is not None:
                try:
                    self.on_smoothed(s)
                except Exception as exc:
                    say(f"warning: the smoothed-estimate callback failed ({type(exc).__name__}: {exc}); it is "
                        "switched off")
                    self.on_smoothed = None
        sm = self.session.smoother
        if sm is not None:
            h.lag_window_s = sm.window_s
            h.lag_changes = list(self.session.lag_changes)

    def _markers_due(self, est: TrackEstimate) -> bool:
        now = self.clock()
        rate = self.config.marker_rate
        due = (rate == 0 or self.last_markers is None or now - self.last_markers >= 1.0 / rate
               or bool(est.rejected) or self.marked_rejected)
        if due:
            self.last_markers = now
            self.marked_rejected = bool(est.rejected)
        return due

    def check_publishers(self) -> None:
        """Note publishers of another message type on the sensor topics (their messages never arrive)."""
        current: dict[tuple[str, str], str] = {}
        for topic in self.topics.values():
            for info in self.node.get_publishers_info_by_topic(topic):
                if info.topic_type != SENSOR_TYPE:
                    known = not info.node_name.startswith("_NODE_NAME_UNKNOWN")  # the graph may lag the endpoint
                    who = f"node {info.node_namespace.rstrip('/')}/{info.node_name}" if known else "a publisher"
                    current[(topic, info.topic_type)] = who
                    self.warn_once(f"type:{topic}:{info.topic_type}",
                                   f"{topic}: {who} publishes {info.topic_type}, expected {SENSOR_TYPE}; "
                                   f"its messages are ignored")
        self.health.wrong_types = current

    def check_name(self) -> None:
        """Warn (once, and in ``/diagnostics``) when another node of this node's name is in the graph:
        both would publish the same topics."""
        ns = self.node.get_namespace()
        same = sum(1 for name, space in self.node.get_node_names_and_namespaces()
                   if name == self.node.get_name() and space == ns)
        self.health.same_name = max(same - 1, 0)
        if same > 1:
            self.warn_once("same-name", f"{same - 1} other node(s) named {self.node.get_fully_qualified_name()} "
                                        "are running: each publishes the same estimate topics (give this one "
                                        "another name: --ros-args -r __node:=NAME)")

    def report(self) -> None:
        """Publish ``/diagnostics`` (the timer callback)."""
        try:
            self.check_publishers()
            self.check_name()
            c = self.health.counts
            for k in ("updates", "rejected", "skipped", "unknown"):
                c[k] = self.session.tracker.counts[k]
            c["isolated"] = self.session.tracker.counts.get("isolated", 0)
            self.health.isolated = self.session.tracker.faults.isolated  # by name (estimation.faults)
            self.pub_diagnostics.publish(self.health.array(self.node.get_clock().now().nanoseconds, self.clock(),
                                                           self.robot.name, len(self.buffer)))
        except Exception as exc:
            self.warn_once("report", f"diagnostics failed ({type(exc).__name__}: {exc})")

    def close(self) -> None:
        """Fuse what is held, publish the last estimate and a last report (before the node goes)."""
        self.stamps.finish()  # a first message no other one confirmed: dropped
        self._count_stamps()
        for m, arrival in self.buffer.drain():
            try:
                self._fuse(m, arrival)
            except Exception as exc:
                self._failed(exc)
        if self.session.pending_stamp is not None:
            self.publish()
        if self.smoothed_out is not None:
            try:
                if self.smoothing is not None:
                    self.smoothing.stop()
                    self.smoothing = None
                self.publish_smoothed(self.session.end_smoothing(), at_end=True)
            except Exception as exc:
                self._failed(exc)
        self.report()
        from rclpy.duration import Duration
        for pub in (self.pub_tip, self.pub_backbone, self.pub_state, self.pub_markers, self.pub_diagnostics,
                    self.pub_tf, *(self.smoothed_out or ())):
            if pub is not None:  # deliver the last messages before the node goes (bounded)
                pub.wait_for_all_acked(Duration(seconds=CLOSE_ACK_S))

    def summary(self) -> str:
        """One line of counts and the NIS."""
        c = self.health.counts
        nis = self.health.nis()
        text = (f"{c['messages']} messages, {c['estimates']} estimates; rejected {c['rejected']}, skipped "
                f"{c['skipped']}, unknown {c['unknown']}, late {c['late']}, malformed {c['malformed']}, errors "
                f"{c['errors']}, implausible stamps {c['implausible_stamp']}")
        if nis is not None:
            inside = "inside" if nis[1] <= nis[0] <= nis[2] else "OUTSIDE"
            text += f"; NIS per dof {nis[0]:.3f} (95% band {nis[1]:.3f}..{nis[2]:.3f}, {inside})"
        if self.health.lag_window_s is not None:
            changes = self.session.lag_changes
            text += (f"; {c.get('smoothed', 0)} smoothed estimates, window {self.health.lag_window_s:g} s"
                     + (f" (shortened {len(changes)} times: {changes[-1]})" if changes else ""))
        return text


class _Stop:
    """SIGINT / SIGTERM set a flag that ends the spin loop (the previous handlers come back after)."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


DRAIN_IDLE_SPINS = 4
"""Spins without a sensor message that end :func:`drain` (a timer or guard condition can take one)."""


def drain(executor: Any, en: EstimatorNode) -> None:
    """Hand every sensor message DDS holds to the node (spin without waiting until none comes)."""
    idle = 0
    while idle < DRAIN_IDLE_SPINS:
        n = en.callbacks
        executor.spin_once(timeout_sec=0.0)
        idle = idle + 1 if en.callbacks == n else 0


def start_line(node: Any, en: EstimatorNode) -> str:
    """The readiness line (what is subscribed and published; whether ``/tf`` is)."""
    c = en.config
    r = en.robot
    subs = ", ".join(en.topics.values()) or "nothing (the description has no sensors)"
    outs = [EST_TIP, EST_BACKBONE, EST_STATE] + ([MARKERS] if c.markers else []) + [DIAGNOSTICS, ROBOT_DESCRIPTION]
    if c.lag > 0:
        outs += [SMOOTHED_TOPICS[t] for t in (EST_TIP, EST_BACKBONE, EST_STATE)] + ([SMOOTHED_MARKERS] if c.markers
                                                                                    else [])
        outs[-1] += f" (fixed lag {c.lag:g} s)"
    tf = ("/tf on" if en.pub_tf is not None else
          "/tf off: tf2_msgs is not importable (it has no pip wheel; source a ROS 2 installation to publish /tf)")
    return (f"ready: node {node.get_fully_qualified_name()}, robot {r.name!r} (state {len(en.names)}), "
            f"subscribed to {subs} ({SENSOR_TYPE}, {describe_qos(c.qos_reliability, c.qos_depth)}), "
            f"reorder {c.reorder * 1e3:g} ms; publishing {', '.join(outs)}; {tf}")


def run_node(config: NodeConfig, ros_args: list[str] | None = None,
             on_estimate: Callable[[TrackEstimate], None] | None = None,
             on_smoothed: Callable[[SmoothedState], None] | None = None) -> EstimatorNode:
    """Run the node until Ctrl-C or SIGTERM; returns it (its counts) after a clean shutdown.

    Raises
    ------
    IscrFusionError
        without ROS 2, for bad ROS arguments or parameters, or an invalid robot description.
    """
    require_rclpy()
    from rclpy.executors import SingleThreadedExecutor
    context = init(["--ros-args", *ros_args] if ros_args else None)
    node = None
    executor = None
    try:
        import rclpy
        try:
            node = rclpy.create_node(NODE_NAME, context=context)
        except Exception as exc:
            raise RosError(f"cannot create the node ({type(exc).__name__}: {str(exc).strip().splitlines()[0]})") \
                from None
        config = declare_parameters(node, config)
        robot = Robot.from_yaml(config.robot)
        en = EstimatorNode(node, robot, config, on_estimate, on_smoothed=on_smoothed)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        with _Stop() as stop:  # late messages are counted by the session, not warned about
            say(start_line(node, en))
            while not stop.requested and context.ok():
                now = en.clock()
                deadline = en.next_deadline(now)
                wait = POLL_S if deadline is None else min(POLL_S, max(deadline - now, 0.0))
                executor.spin_once(timeout_sec=wait)
                if deadline is None or en.clock() < deadline:
                    continue  # the callbacks fused what the other topics cover
                drain(executor, en)  # take everything DDS already holds before a timeout releases anything
                try:
                    en.service(en.clock())
                except Exception as exc:
                    en._failed(exc)
            drain(executor, en)  # at the end, take what DDS has delivered but not handed over yet
            en.close()
        say(f"stopped: {en.summary()}")
        return en
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()  # type: ignore[no-untyped-call]  # rclpy's Node.destroy_node is unannotated
        context.try_shutdown()
