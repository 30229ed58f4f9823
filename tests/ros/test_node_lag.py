"""``ros --lag S`` over real DDS: ``ros-play`` of a recording -> the node -> a recorder, each its own
process.  The smoothed topics arrive, one estimate per strings message stamped with its
measurement time, about S behind the newest message, with the values of ``track --lag S``."""
from __future__ import annotations

import time

import numpy as np
import pytest
from test_node import recorded, stop

from helpers import ROBOT, wait_for_line
from iscr_fusion.cli import main as cli
from iscr_fusion.io.bags import read_estimates, write_simulation
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
LAG = 0.2
RATE = 25.0


@pytest.mark.slow
def test_the_node_publishes_the_smoothed_stream_lag_behind(procs, tmp_path, capsys):
    robot = Robot.from_yaml(ROBOT)
    sim = simulate(robot, duration=3.0, rate=RATE, seed=17, outlier_rate=0.02)
    write_simulation(sim, tmp_path / "rec")
    assert cli(["track", str(tmp_path / "rec"), "--robot", ROBOT, "--out", str(tmp_path / "est"), "--lag", str(LAG),
                "--quiet"]) == 0
    want = read_estimates(tmp_path / "est", smoothed=True)
    n = len(sim.strings)
    node = procs.cli("ros", "--robot", ROBOT, "--lag", str(LAG), "--reorder", "0.5", "--diagnostics-period", "0.2",
                     "--marker-rate", "0")
    ready = wait_for_line(node.stderr, "ready: node")
    assert "/iscr/estimate/smoothed/tip" in ready and f"fixed lag {LAG:g} s" in ready, ready
    recorder = procs.tool("record", str(tmp_path / "out.json"), "--expect", str(n), "--smoothed")
    wait_for_line(recorder.stdout, "recorder ready")
    play = procs.cli("ros-play", str(tmp_path / "rec"), "--rate", "1")
    assert "published" in wait_for_line(play.stdout, "published", timeout_s=60)
    assert play.wait(30) == 0
    time.sleep(3.0)  # the node fuses what is in flight; stopping it publishes the states still in the window
    rc, err = stop(node)
    wait_for_line(recorder.stdout, "recorder done", timeout_s=60)
    assert rc == 0 and "Traceback" not in err, err
    assert f"{n} smoothed estimates" in err, err
    out = recorded(tmp_path / "out.json")
    assert out["graph"]["/iscr/estimate/smoothed/tip"] == ["geometry_msgs/msg/PoseWithCovarianceStamped"]
    assert out["graph"]["/iscr/estimate/smoothed/markers"] == ["visualization_msgs/msg/MarkerArray"]

    # one smoothed estimate per strings message, stamped with its measurement time, in order
    stamps = [m["t"] for m in out["smoothed_tip"]]
    assert stamps == [m["t"] for m in out["tip"]] == want.t_ns.tolist()
    assert {m["frame"] for m in out["smoothed_tip"]} == {"base"}
    # S behind the newest EKF estimate received, plus at most two strings intervals (a state is added
    # to the window when the next strings message arrives, and leaves it once one more than S younger
    # is added), give or take one (two topics, one executor at the recorder); the states still in
    # the window at the end come out when the node stops
    behind = np.array([(m["newest"] - m["t"]) * 1e-9 for m in out["smoothed_tip"]
                       if m["newest"] is not None and m["t"] < stamps[-1] - LAG * 1e9 - 2e9 / RATE])
    assert len(behind) > n // 2
    assert np.all(behind >= LAG - 1.5 / RATE) and np.all(behind <= LAG + 3.0 / RATE), behind
    assert LAG <= np.median(behind) <= LAG + 2.0 / RATE + 1e-9, np.median(behind)

    # the node's own report: the window, the smoothed latency and how far behind
    v = out["diagnostics"][-1][0]["values"]
    assert int(v["smoothed"]) == n and "smoothed_latency_p99_ms" in v
    assert float(v["smoothed_latency_max_ms"]) < 2000.0  # (not the states published when the node stopped)
    assert LAG <= float(v["smoothed_behind_median_s"]) <= LAG + 2.0 / RATE + 1e-9, v
    with capsys.disabled():
        print(f"\n  ros --lag {LAG:g}: smoothed {np.median(behind):.3f} s behind (median), window shortened "
              f"{v['lag_shortened']}, smoothed latency p99 {v['smoothed_latency_p99_ms']} ms")
    # the values of track --lag (unless the node had to shorten its window: then it says so)
    if v["lag_shortened"] == "0":
        assert float(v["lag_window_s"]) == LAG
        k = len(want.mean[0])
        means = np.array([s["data"][:k] for s in out["smoothed_state"]])
        covs = np.array([np.reshape(s["data"][k:], (k, k)) for s in out["smoothed_state"]])
        np.testing.assert_allclose(means, np.array(want.mean), rtol=0, atol=1e-6)
        np.testing.assert_allclose(covs, np.array(want.cov), rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.array([m["pose"][:3] for m in out["smoothed_tip"]]), want.tip[:, :3, 3],
                                   rtol=0, atol=1e-6)
    else:
        assert "->" in v["lag_shortened"] and float(v["lag_window_s"]) < LAG
    ma = out["smoothed_markers"]
    assert ma and {m["ns"] for m in ma[0]} == {"smoothed/backbone", "smoothed/tip"}
