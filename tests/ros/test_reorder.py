"""The node's reorder buffer (pure Python): stamp order across topics, the 20 ms default hold, start-up."""
from __future__ import annotations

import pytest

from iscr_fusion.conventions import REORDER_S
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.ros.reorder import STALE_S, ReorderBuffer

MS = 1_000_000


def m(kind: str, t_ms: int) -> Measurement:
    return Measurement(t_ms * MS, kind, {})


def released(buf: ReorderBuffer, now: float) -> list[tuple[str, int]]:
    return [(x.kind, x.t_ns // MS) for x, _ in buf.pop_ready(now)]


def test_defaults():
    assert REORDER_S == 0.02 and STALE_S == 1.0


def test_streams_merge_in_stamp_order_as_soon_as_the_other_topic_covers_them():
    b = ReorderBuffer(["strings", "joints"])
    b.push(m("strings", 0), 0.000)
    assert released(b, 0.000) == []              # joints not seen yet: wait
    b.push(m("joints", 0), 0.001)
    assert released(b, 0.001) == [("strings", 0), ("joints", 0)]  # ties: strings first
    b.push(m("strings", 10), 0.002)
    b.push(m("strings", 20), 0.003)
    assert released(b, 0.003) == []              # joints' watermark is 0
    assert not b.complete(10 * MS, 0.003)
    b.push(m("joints", 15), 0.004)
    assert released(b, 0.004) == [("strings", 10), ("joints", 15)]
    assert b.complete(10 * MS, 0.004) and not b.complete(20 * MS, 0.004)
    b.push(m("joints", 20), 0.005)
    assert released(b, 0.005) == [("strings", 20), ("joints", 20)]
    assert b.complete(20 * MS, 0.005) and len(b) == 0


def test_a_lagging_topic_holds_the_others_at_most_the_window():
    b = ReorderBuffer(["strings", "joints"], window_s=0.02)
    b.push(m("strings", 0), 0.0)
    b.push(m("joints", 0), 0.0)
    released(b, 0.0)
    b.push(m("strings", 10), 0.100)
    assert released(b, 0.119) == []
    assert b.next_deadline(0.119) == pytest.approx(0.120)
    assert released(b, 0.1201) == [("strings", 10)]
    b.push(m("joints", 5), 0.121)                # older than a released message: late (the tracker refuses it)
    assert released(b, 0.121) == [("joints", 5)]


def test_at_start_up_a_topic_not_seen_yet_is_awaited_longer_than_the_window():
    """DDS discovery can deliver one topic tens of ms before the other: the first messages still merge."""
    b = ReorderBuffer(["strings", "joints"], window_s=0.02, stale_s=1.0)
    b.push(m("strings", 0), 0.0)
    b.push(m("strings", 10), 0.01)
    assert released(b, 0.5) == []                # joints awaited for stale_s
    assert b.next_deadline(0.5) == pytest.approx(1.0)
    b.push(m("joints", 0), 0.6)
    b.push(m("joints", 10), 0.6)
    assert released(b, 0.6) == [("strings", 0), ("joints", 0), ("strings", 10), ("joints", 10)]
    c = ReorderBuffer(["strings", "joints"], window_s=0.02, stale_s=1.0)
    c.push(m("strings", 0), 0.0)
    assert released(c, 0.99) == [] and released(c, 1.0) == [("strings", 0)]  # joints never came


def test_a_stale_topic_is_not_waited_for():
    b = ReorderBuffer(["strings", "joints"], window_s=0.02, stale_s=1.0)
    b.push(m("joints", 0), 0.0)
    b.push(m("strings", 0), 0.0)
    released(b, 0.0)
    b.push(m("strings", 10), 2.0)                # joints silent for 2 s
    assert released(b, 2.0) == [("strings", 10)]
    assert b.complete(10 * MS, 2.0)


def test_a_new_publisher_is_awaited_and_a_new_recording_restarts():
    b = ReorderBuffer(["strings", "joints"], window_s=0.02, stale_s=1.0)
    b.push(m("joints", 0), 0.0)
    b.push(m("strings", 0), 0.0)
    released(b, 0.0)
    b.expect("joints", 5.0)                      # a joints publisher matched after a silence
    b.push(m("strings", 10), 5.01)
    assert released(b, 5.2) == []
    b.push(m("joints", 10), 5.3)
    assert released(b, 5.3) == [("strings", 10), ("joints", 10)]
    b.restart(6.0)                               # the stamps jumped back: watermarks are gone
    b.push(m("strings", 0), 6.0)
    assert released(b, 6.0) == []
    b.push(m("joints", 0), 6.001)
    assert released(b, 6.001) == [("strings", 0), ("joints", 0)]


def test_drain_releases_everything_in_order():
    b = ReorderBuffer(["strings", "joints"])
    for kind, t in [("strings", 30), ("strings", 10), ("joints", 20), ("joints", 10)]:
        b.push(m(kind, t), 0.0)
    assert [(x.kind, x.t_ns // MS) for x, _ in b.drain()] == [("strings", 10), ("joints", 10), ("joints", 20),
                                                               ("strings", 30)]
    assert b.next_deadline(0.0) is None
