"""``iscr-fusion ros-play``: a recording's sensor messages onto the ROS 2 graph, in stamp order.

Each :class:`~iscr_fusion.estimation.types.Measurement` becomes a ``sensor_msgs/msg/JointState``
(``header.stamp`` its time, ``name``/``position`` its readings) on the strings or the joints topic,
paced at ``rate`` times the recording's speed (0: as fast as the middleware takes them).  Before
the first message, ros-play waits (up to ``wait_s``) until every topic it publishes has a
subscriber; with reliable QoS it waits for the acknowledgement of each topic's first message
(the subscriber's side of a DDS match can lag the publisher's by tens of milliseconds) and,
before it exits, of every message, so a replay into a running ``iscr-fusion ros`` loses nothing.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ..estimation.types import Measurement
from .runtime import describe_qos, init, require_rclpy, sensor_qos

ACK_TIMEOUT_S = 30.0
"""Longest wait for the subscribers' acknowledgements at the end [s]."""
HEARTBEAT_NS = 20_000_000
"""Heartbeat period of ros-play's writers with Fast DDS [ns] (its default is 3 s)."""
FASTDDS_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="iscr_fusion_play" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>{HEARTBEAT_NS}</nanosec></heartbeatPeriod></times>
  </publisher>
</profiles>
"""
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


@contextmanager
def fast_heartbeat() -> Iterator[None]:
    """With Fast DDS (the default rmw) and no profile of the user's: a writer profile with a
    :data:`HEARTBEAT_NS` heartbeat, for this process only.

    A subscriber's side of a DDS match can complete after the publisher's: the messages sent in
    between are dropped by the subscriber and sent again at the writer's next heartbeat (after up
    to 3 s by default), which would reach ``iscr-fusion ros`` out of order.  A short heartbeat
    closes that gap within milliseconds.
    """
    rmw = os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if rmw != "rmw_fastrtps_cpp" or any(v in os.environ for v in PROFILE_VARIABLES):
        yield
        return
    with tempfile.TemporaryDirectory(prefix="iscr-fusion-play-") as d:
        path = Path(d) / "fastdds_profile.xml"
        path.write_text(FASTDDS_PROFILE)
        for v in PROFILE_VARIABLES:
            os.environ[v] = str(path)
        try:
            yield
        finally:
            for v in PROFILE_VARIABLES:
                os.environ.pop(v, None)


def say(line: str) -> None:
    """One status line of ros-play on stderr."""
    sys.stderr.write(f"iscr-fusion ros-play: {line}\n")
    sys.stderr.flush()


@dataclass
class PlayResult:
    """What was published: messages per kind, seconds, whether every subscriber acknowledged."""

    counts: dict[str, int]
    elapsed_s: float
    acknowledged: bool
    matched: bool


def play(measurements: Sequence[Measurement], topics: dict[str, str], rate: float = 1.0, wait_s: float = 10.0,
         reliability: str = "reliable", depth: int = 0, frame_id: str = "",
         ros_args: list[str] | None = None) -> PlayResult:
    """Publish ``measurements`` (any order; sent in stamp order, strings before joints at equal
    stamps) on ``topics`` (kind -> topic); see the module docstring.  Ctrl-C stops early."""
    require_rclpy()
    import rclpy
    from sensor_msgs.msg import JointState

    from .messages import joint_state
    order = sorted(measurements, key=lambda m: (m.t_ns, m.kind != "strings"))
    kinds = sorted({m.kind for m in order})
    with fast_heartbeat():
        context = init(["--ros-args", *ros_args] if ros_args else None)
        node = rclpy.create_node("iscr_fusion_play", context=context)
    counts = dict.fromkeys(kinds, 0)
    acked = True
    try:
        qos = sensor_qos(reliability, depth)
        pubs = {k: node.create_publisher(JointState, topics[k], qos) for k in kinds}
        deadline = time.monotonic() + wait_s
        while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.01)  # graph discovery; no ROS callbacks to serve
        matched = all(p.get_subscription_count() > 0 for p in pubs.values())
        if not matched:
            missing = [topics[k] for k, p in pubs.items() if p.get_subscription_count() == 0]
            say(f"no subscriber on {', '.join(missing)} after {wait_s:g} s; publishing anyway")
        say(f"publishing {len(order)} messages ({', '.join(f'{topics[k]}' for k in kinds)}; "
            f"{describe_qos(reliability, depth)}) at {'full speed' if rate == 0 else f'{rate:g}x'}")
        from rclpy.duration import Duration
        t0 = time.perf_counter()
        try:
            for m in order:
                if rate > 0:
                    due = t0 + (m.t_ns - order[0].t_ns) * 1e-9 / rate
                    pause = due - time.perf_counter()
                    if pause > 0:
                        time.sleep(pause)
                pubs[m.kind].publish(joint_state(m, frame_id))
                counts[m.kind] += 1

        except KeyboardInterrupt:
            say("interrupted")
        if reliability == "reliable":
            acked = all(p.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S)) for p in pubs.values())
        elapsed = time.perf_counter() - t0
    finally:
        node.destroy_node()  # type: ignore[no-untyped-call]  # rclpy's Node.destroy_node is unannotated
        context.try_shutdown()
    return PlayResult(counts, elapsed, acked, matched)
