"""The node's parameters are bounded exactly as the command-line flags: one table
(``iscr_fusion/ros/bounds.py``) read by ``ros``'s and ``track``'s flags and by
:meth:`NodeConfig.checked`; each probe value is accepted by all or refused by all, with the same words."""
from __future__ import annotations

import math
from dataclasses import fields

import pytest

from iscr_fusion.cli.parser import build_parser
from iscr_fusion.conventions import DEFAULT_GATE, DISKS_PER_SEGMENT, MARKER_RATE, OUTPUT_DEPTH, POINTS_PER_SEGMENT
from iscr_fusion.errors import IscrFusionError
from iscr_fusion.ros.bounds import BOUNDS
from iscr_fusion.ros.config import NodeConfig


def probes(name: str) -> list[float]:
    b = BOUNDS[name]
    step = 1 if b.integer else 1e-9 * max(1.0, abs(b.hi))
    out = [b.lo, b.hi, b.lo - step, b.hi + step, (b.lo + b.hi) / 2, -1, 0, 1, 1000, 10**20, 1.5]
    if b.integer:
        out.append(b.lo + 0.5)
    return out


def cli_accepts(command: list[str], flag: str, value: float, capsys) -> tuple[bool, str]:
    try:
        build_parser().parse_args([*command, f"{flag}={value!r}"])
    except SystemExit:
        return False, capsys.readouterr().err
    return True, ""


def node_accepts(name: str, value: float) -> tuple[bool, str]:
    try:
        NodeConfig(robot="r.yaml", **{name: value}).checked()
    except IscrFusionError as exc:
        return False, str(exc)
    return True, ""


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_ros_parameter_bounds_equal_the_flags(name, capsys):
    flag = "--" + name.replace("_", "-")
    for v in probes(name):
        node_ok, node_err = node_accepts(name, v)
        cli_ok, cli_err = cli_accepts(["ros"], flag, v, capsys)
        assert node_ok == cli_ok, (name, v, node_err, cli_err)
        if not node_ok and BOUNDS[name].text() in node_err:
            assert BOUNDS[name].text() in cli_err  # the same words
        if name in ("gate", "iterations", "points_per_segment"):  # track's flags read the same bounds
            track_ok, _ = cli_accepts(["track", "--udp", "127.0.0.1:0", "--robot", "r.yaml"], flag, v, capsys)
            assert track_ok == node_ok, (name, v)


def test_the_issue_values_are_refused_by_both():
    assert not node_accepts("iterations", 1000)[0] and not node_accepts("iterations", 10**20)[0]
    assert not node_accepts("iterations", "10^20")[0]  # type: ignore[arg-type]
    assert not node_accepts("gate", math.nan)[0] and not node_accepts("gate", True)[0]  # type: ignore[arg-type]


def test_every_number_of_the_node_is_bounded_and_the_defaults_are_inside():
    numbers = {f.name for f in fields(NodeConfig) if f.type in ("int", "float")}
    assert numbers == set(BOUNDS)
    for name, v in {"gate": DEFAULT_GATE, "points_per_segment": POINTS_PER_SEGMENT, "disks": DISKS_PER_SEGMENT,
                    "output_depth": OUTPUT_DEPTH, "marker_rate": MARKER_RATE}.items():
        assert BOUNDS[name].contains(v)
    assert NodeConfig(robot="r.yaml").checked() == NodeConfig(robot="r.yaml")
