"""Advice where a number is out of band: an OUTSIDE NIS says what it means and suggests ``tune``
(the run summary, and the live node's /diagnostics)."""
from __future__ import annotations

from typing import ClassVar

import pytest

from iscr_fusion.cli.report import summary_text
from iscr_fusion.estimation.health import nis_advice
from iscr_fusion.estimation.types import RunResult


class Counts:
    n_messages = 100
    n_strings = 50
    unknown_names: ClassVar[dict[str, int]] = {}
    faults: ClassVar[dict[str, int]] = {}


def _summary(per_dof: float) -> str:
    res = RunResult("ekf", [], [], [], 0, [], nis=[(per_dof * 8, 8)] * 50)
    return summary_text(res, Counts())


def test_nis_advice_names_the_direction_and_tune():
    assert nis_advice(1.0, 0.9, 1.1) is None
    low, high = nis_advice(0.4, 0.9, 1.1), nis_advice(2.0, 0.9, 1.1)
    assert low is not None and "too large" in low and "iscr-fusion tune" in low
    assert high is not None and "too small" in high and "iscr-fusion tune" in high


@pytest.mark.parametrize("per_dof,outside", [(0.4, True), (1.0, False), (3.0, True)])
def test_summary_explains_an_outside_nis(per_dof, outside):
    text = _summary(per_dof)
    assert ("OUTSIDE" in text) == outside
    assert ("iscr-fusion tune" in text) == outside
    if outside:
        line = next(x for x in text.splitlines() if "OUTSIDE its band means" in x)
        assert ("too large" if per_dof < 1 else "too small") in line


def test_node_diagnostics_warn_with_the_advice():
    pytest.importorskip("diagnostic_msgs", reason="the ROS 2 wheels (extra ros)")
    from iscr_fusion.ros.diagnostics import OK, WARN, Health
    for per_dof, level in ((0.3, WARN), (1.0, OK)):
        h = Health()
        for _ in range(200):
            h.add_nis(per_dof * 8, 8)
        got, msg, _kv = h.values(1.0, 0)
        assert got == level
        assert ("iscr-fusion tune" in msg) == (level == WARN), msg
