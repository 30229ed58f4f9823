"""``/diagnostics`` names the isolated sensors (issue 23)."""
from __future__ import annotations

import pytest

pytest.importorskip("diagnostic_msgs")

from iscr_fusion.ros.diagnostics import OK, WARN, Health


def test_isolated_sensors_are_named_and_warned_about():
    h = Health()
    level, _, kv = h.values(0.0, 0)
    assert level == OK and dict(kv)["isolated_sensors"] == "" and dict(kv)["isolated"] == "0"
    h.isolated = {"seg1/s1": "stuck", "seg2/t3": "at its geometric bound"}
    h.counts["isolated"] = 12
    level, msg, kv = h.values(1.0, 0)
    assert level == WARN and "isolated: seg1/s1, seg2/t3" in msg
    assert dict(kv)["isolated_sensors"] == "seg1/s1 (stuck); seg2/t3 (at its geometric bound)"
    assert dict(kv)["isolated"] == "12"
    assert h.array(0, 2.0, "iscr", 0).status[0].level == bytes([WARN])
