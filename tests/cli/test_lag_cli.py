"""``track --lag S`` end to end: the estimate bag carries the fixed-lag smoother's stream on
``/iscr/estimate/smoothed/*`` beside the EKF's (unchanged), equal to ``smooth --window S``; held
(``--rrd``), streamed and live UDP runs agree; ``evaluate`` reports both streams side by side."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import ROBOT, wait_for_line
from iscr_fusion.cli import main
from iscr_fusion.io.bags import read_estimates, read_for_robot
from iscr_fusion.io.udp import recording_packets, send_packets
from iscr_fusion.kinematics.robot import Robot

EXE = str(Path(sys.executable).parent / "iscr-fusion")
LAG = "0.3"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("lag")
    assert main(["simulate", "--robot", ROBOT, "--out", str(d / "in"), "--duration", "2", "--rate", "20",
                 "--quiet", "--outlier-rate", "0.02", "--seed", "5"]) == 0
    for name, extra in {"lag": ["track", "--lag", LAG], "plain": ["track"], "window": ["smooth", "--window", LAG],
                        "held": ["track", "--lag", LAG, "--rrd", str(d / "held.rrd")]}.items():
        assert main([extra[0], str(d / "in"), "--robot", ROBOT, "--out", str(d / name), "--quiet", *extra[1:]]) == 0
    return d


def close(a, b, tol=1e-6):
    return (a.t_ns.tolist() == b.t_ns.tolist()
            and max(np.abs(x - y).max() for x, y in zip(a.mean, b.mean)) < tol
            and max(np.abs(x - y).max() for x, y in zip(a.cov, b.cov)) < tol
            and np.abs(a.tip - b.tip).max() < tol and np.abs(a.tip_cov - b.tip_cov).max() < tol)


def test_track_lag_writes_both_streams_the_smoothed_one_is_smooth_window(runs):
    lag, plain, window = (read_estimates(runs / n) for n in ("lag", "plain", "window"))
    smoothed = read_estimates(runs / "lag", smoothed=True)
    assert {"/iscr/estimate/smoothed/tip", "/iscr/estimate/smoothed/backbone",
            "/iscr/estimate/smoothed/state"} <= lag.topics
    assert not any("smoothed" in t for t in plain.topics)  # without --lag the bag is as before
    # the EKF's stream is unchanged by the smoother beside it
    assert lag.t_ns.tolist() == plain.t_ns.tolist()
    assert np.array_equal(lag.tip, plain.tip) and all(np.array_equal(a, b) for a, b in zip(lag.cov, plain.cov))
    # the smoothed stream is what smooth --window S reports for every state (stamps: the measurement times)
    assert close(smoothed, window)
    assert smoothed.t_ns.tolist() == plain.t_ns.tolist()
    assert all(np.array_equal(a, b) for a, b in zip(smoothed.backbone, window.backbone))
    # the held run (drawn to rerun) gives the same two streams
    held, held_s = read_estimates(runs / "held"), read_estimates(runs / "held", smoothed=True)
    assert close(held, lag, 1e-12) and close(held_s, smoothed, 1e-12)
    from rerun.chunk import RrdReader
    ents = {ch.entity_path for ch in RrdReader(str(runs / "held.rrd")).stream()}
    for e in ("/world/backbone", "/world/smoothed/backbone", "/world/smoothed/tip", "/plots/state/j1/mean",
              "/plots/smoothed/state/j1/mean"):
        assert e in ents, e  # rerun shows both streams


def test_the_summary_shows_both_streams(runs, capsys, tmp_path):
    assert main(["track", str(runs / "in"), "--robot", ROBOT, "--lag", LAG]) == 0
    out = capsys.readouterr().out
    assert "fixed-lag smoother: 41 smoothed estimates beside the EKF's 41, lag 0.3 s" in out, out
    assert "ms per update" in out and "fixed-lag window: 0.3 s throughout" in out


def test_evaluate_reports_both_streams(runs, capsys):
    assert main(["evaluate", str(runs / "lag"), "--truth", str(runs / "in")]) == 0
    out = capsys.readouterr().out
    assert "lag: 41 estimates matched" in out and "lag (fixed-lag smoothed stream): 41 estimates matched" in out
    assert "smoothed / EKF: tip position RMS" in out
    assert main(["evaluate", str(runs / "lag"), "--truth", str(runs / "in"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["smoothed"]["estimates"] == d["estimates"] == 41
    ratio = d["smoothed"]["tip_position"]["rms"] / d["tip_position"]["rms"]
    assert 0 < ratio < 1.5
    assert main(["evaluate", str(runs / "plain"), "--truth", str(runs / "in"), "--json"]) == 0
    assert "smoothed" not in json.loads(capsys.readouterr().out)  # a bag without the stream: as before


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "x", "61"])
def test_a_bad_lag_is_one_line(runs, tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as e:
        main(["track", str(runs / "in"), "--robot", ROBOT, "--lag", bad, "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--lag" in err and "Traceback" not in err and not (tmp_path / "o").exists()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_track_udp_lag_is_the_replay(runs, tmp_path):
    """The live UDP session's smoothed stream (streamed to the bag) is the replay's."""
    robot = Robot.from_yaml(ROBOT)
    packets = recording_packets(robot, read_for_robot(runs / "in", robot).measurements)
    port = free_port()
    p = subprocess.Popen([EXE, "track", "--udp", f"127.0.0.1:{port}", "--robot", ROBOT, "--out", str(tmp_path / "live"),
                          "--lag", LAG, "--max-packets", str(len(packets)), "--idle-timeout", "20"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_line(p.stderr, "listening on")
    send_packets(packets, "127.0.0.1", port)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert "fixed-lag smoother: 41 smoothed estimates" in out, out
    assert close(read_estimates(tmp_path / "live", smoothed=True), read_estimates(runs / "lag", smoothed=True), 1e-9)
    assert close(read_estimates(tmp_path / "live"), read_estimates(runs / "lag"), 1e-12)
