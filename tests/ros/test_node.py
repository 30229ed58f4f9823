"""The live node over real DDS, every part its own process: ``ros-play`` of a simulated recording ->
``iscr-fusion ros`` -> a recorder of every output; the estimates equal ``iscr-fusion track`` on the
same bag.  Bad input: no rclpy, a wrong message type, NaN/inf/malformed messages, an invalid robot.

Each test has its own ROS_DOMAIN_ID (fixture ``ros_env``); the processes synchronise on their
readiness lines (the recorder prints its own once every subscription matched the node's publishers).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml

from helpers import ROBOT, wait_for_line
from iscr_fusion.cli import main as cli
from iscr_fusion.conventions import POINTS_PER_SEGMENT
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.io.bags import read_estimates, write_simulation
from iscr_fusion.kinematics.lie import rotation_from_quaternion
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A simulated recording with outliers and dropouts, and ``iscr-fusion track`` of it."""
    d = tmp_path_factory.mktemp("ros")
    robot = Robot.from_yaml(ROBOT)
    sim = simulate(robot, duration=2.0, rate=25.0, seed=11, outlier_rate=0.03, dropout_rate=0.03)
    write_simulation(sim, d / "rec")
    assert cli(["track", str(d / "rec"), "--robot", ROBOT, "--out", str(d / "est"), "--quiet"]) == 0
    return d / "rec", read_estimates(d / "est"), len(sim.strings)


def stop(p: subprocess.Popen, timeout: float = 30.0) -> tuple[int, str]:
    """SIGINT (Ctrl-C) and the exit status with the rest of stderr."""
    from helpers import _LEFTOVER
    p.send_signal(signal.SIGINT)
    rest = _LEFTOVER.pop(p.stderr.fileno(), b"")
    _, err = p.communicate(timeout=timeout)
    err = rest + err
    return p.returncode, err.decode()


def lines_until(stream, texts: list[str], timeout_s: float = 30.0) -> dict[str, str]:
    """Read lines of ``stream`` until one contains each of ``texts``; the first such line of each."""
    found: dict[str, str] = {}
    while len(found) < len(texts):
        line = wait_for_line(stream, "", timeout_s)
        found.update({t: line for t in texts if t in line and t not in found})
    return found


def recorded(path) -> dict:
    return json.loads(path.read_text())


def test_ros_play_to_node_equals_track(procs, bags, tmp_path):
    rec, track, n = bags
    node = procs.cli("ros", "--robot", ROBOT, "--reorder", "0.5", "--diagnostics-period", "0.2", "--marker-rate", "0")
    wait_for_line(node.stderr, "ready: node")
    recorder = procs.tool("record", str(tmp_path / "out.json"), "--expect", str(n))
    wait_for_line(recorder.stdout, "recorder ready")
    play = procs.cli("ros-play", str(rec), "--rate", "4")
    assert "published" in wait_for_line(play.stdout, "published", timeout_s=60)
    assert play.wait(30) == 0
    wait_for_line(recorder.stdout, "recorder done", timeout_s=60)
    rc, err = stop(node)
    assert rc == 0 and "Traceback" not in err, err
    assert f"stopped: {2 * n} messages, {n} estimates" in err and "late 0" in err, err
    out = recorded(tmp_path / "out.json")

    # every output topic, with its type
    types = {"/iscr/estimate/tip": "geometry_msgs/msg/PoseWithCovarianceStamped",
             "/iscr/estimate/backbone": "geometry_msgs/msg/PoseArray",
             "/iscr/estimate/state": "std_msgs/msg/Float64MultiArray",
             "/iscr/estimate/markers": "visualization_msgs/msg/MarkerArray",
             "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/robot_description": "std_msgs/msg/String"}
    for topic, ty in types.items():
        assert out["graph"].get(topic) == [ty], (topic, out["graph"].get(topic))

    # the estimates equal track's: stamps, frames, means, covariances, tip poses and covariances, backbone
    assert len(out["tip"]) == len(out["backbone"]) == len(out["state"]) == len(out["markers"]) == n, \
        (err, [m["t"] for m in out["tip"]], [m["t"] for m in out["backbone"]])
    assert [m["t"] for m in out["tip"]] == track.t_ns.tolist() == [m["t"] for m in out["backbone"]]
    assert {m["frame"] for m in out["tip"] + out["backbone"]} == {"base"}
    k = len(track.mean[0])
    means = np.array([s["data"][:k] for s in out["state"]])
    covs = np.array([np.reshape(s["data"][k:], (k, k)) for s in out["state"]])
    assert np.allclose(means, np.array(track.mean), rtol=0, atol=1e-9)
    assert np.allclose(covs, np.array(track.cov), rtol=0, atol=1e-9)
    tip_cov = np.array([np.reshape(m["cov"], (6, 6)) for m in out["tip"]])
    assert np.allclose(tip_cov, track.tip_cov, rtol=0, atol=1e-9)
    tip_p = np.array([m["pose"][:3] for m in out["tip"]])
    assert np.allclose(tip_p, track.tip[:, :3, 3], rtol=0, atol=1e-9)
    R = rotation_from_quaternion(np.array([m["pose"][3:] for m in out["tip"]]))
    assert np.allclose(R, track.tip[:, :3, :3], rtol=0, atol=1e-9)
    bb = np.array([[p[:3] for p in m["poses"]] for m in out["backbone"]])
    assert bb.shape[1] == 2 * POINTS_PER_SEGMENT
    assert np.allclose(bb, np.array(track.backbone)[:, :, :3, 3], rtol=0, atol=1e-9)

    # the state is labelled: state, covariance, then each state's name
    robot = Robot.from_yaml(ROBOT)
    s0 = out["state"][0]
    assert s0["labels"][:2] == ["state", "covariance"] and s0["sizes"][:2] == [k, k * k]
    assert s0["labels"][2:] == StateLayout(robot).names and StateLayout(robot).names[-1] == "seg2/strain"

    # markers: stamped like the estimate, in the base frame, every namespace; rejected readings highlighted
    previous: set[int] = set()
    for ma, tip in zip(out["markers"], out["tip"]):
        assert {m["t"] for m in ma} == {tip["t"]} and {m["frame"] for m in ma} == {"base"}
        assert len({(m["ns"], m["id"]) for m in ma}) == len(ma)
        spaces = {m["ns"] for m in ma}
        assert {"backbone", "disks", "ellipsoids", "tip", "strings"} <= spaces
        assert sum(m["ns"] == "disks" for m in ma) == 2 * POINTS_PER_SEGMENT
        assert next(m for m in ma if m["ns"] == "backbone")["points"] == 2 * POINTS_PER_SEGMENT
        now = {m["id"] for m in ma if m["ns"] == "rejected" and m["action"] == 0}
        assert {m["id"] for m in ma if m["ns"] == "rejected" and m["action"] == 2} == previous - now  # DELETE
        previous = now
        tipm = next(m for m in ma if m["ns"] == "tip")
        assert np.allclose(tipm["pose"][:3], tip["pose"][:3])
        axes = 2 * 2.0 * np.sqrt(np.linalg.eigvalsh(np.reshape(tip["cov"], (6, 6))[:3, :3]))
        assert np.allclose(sorted(tipm["scale"]), sorted(axes), rtol=1e-9)
    rejected = [m for ma in out["markers"] for m in ma if m["ns"] == "rejected"]
    assert rejected and any(m["text"].startswith("rejected ") for m in rejected)

    # diagnostics: the NIS against its band, counts, rate and latency; the NIS is track's
    last = out["diagnostics"][-1][0]
    v = last["values"]
    assert last["name"] == "iscr_fusion: estimator" and last["hardware_id"] == "iscr"
    for key in ("nis_per_dof", "nis_band_lo", "nis_band_hi", "rejected", "skipped", "update_rate_hz",
                "latency_median_ms", "latency_p99_ms", "late", "malformed"):
        assert key in v, key
    assert int(v["estimates"]) == n and int(v["messages"]) == 2 * n and int(v["rejected"]) > 0
    assert float(v["nis_band_lo"]) < 1 < float(v["nis_band_hi"])
    from iscr_fusion.estimation.replay import run_tracker
    from iscr_fusion.evaluation.consistency import nis_statistics
    from iscr_fusion.io.bags import read_for_robot
    st = nis_statistics(run_tracker(robot, read_for_robot(rec, robot).measurements).nis)
    assert float(v["nis_per_dof"]) == pytest.approx(st["mean_per_dof"], rel=1e-5)
    assert float(v["nis_band_lo"]) == pytest.approx(st["band_lo"], rel=1e-5)

    # the URDF on /robot_description is the one of iscr-fusion urdf
    from iscr_fusion.kinematics.urdf import urdf_xml
    assert out["robot_description"] == [urdf_xml(robot)]


def test_the_node_on_the_shipped_recording_gives_the_golden_track_estimates(procs, tmp_path):
    """``ros-play`` of the shipped recording into the node, over real DDS: its estimates are the
    stored golden ``track`` outputs (``tests/golden.py``, written before the online session existed):
    stamps, means, covariances and tip covariances to 1e-9, tip poses and backbones too."""
    import golden
    want = golden.load("track-iscr")
    n = len(want["t_ns"])
    node = procs.cli("ros", "--robot", ROBOT, "--reorder", "0.5", "--diagnostics-period", "0.5", "--marker-rate", "0")
    wait_for_line(node.stderr, "ready: node")
    recorder = procs.tool("record", str(tmp_path / "out.json"), "--expect", str(n))
    wait_for_line(recorder.stdout, "recorder ready")
    play = procs.cli("ros-play", str(golden.BAGS["iscr"]), "--rate", "4")
    assert "published" in wait_for_line(play.stdout, "published", timeout_s=60)
    assert play.wait(30) == 0
    wait_for_line(recorder.stdout, "recorder done", timeout_s=60)
    rc, err = stop(node)
    assert rc == 0 and "Traceback" not in err, err
    assert f"{n} estimates" in err and "late 0" in err and "errors 0" in err, err
    out = recorded(tmp_path / "out.json")
    assert [m["t"] for m in out["tip"]] == want["t_ns"].tolist() == [m["t"] for m in out["backbone"]]
    assert len(out["state"]) == n
    k = want["state_mean"].shape[1]
    means = np.array([s["data"][:k] for s in out["state"]])
    covs = np.array([np.reshape(s["data"][k:], (k, k)) for s in out["state"]])
    np.testing.assert_allclose(means, want["state_mean"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(covs, want["state_cov"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([np.reshape(m["cov"], (6, 6)) for m in out["tip"]]), want["tip_cov"],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([m["pose"][:3] for m in out["tip"]]), want["tip"][:, :3, 3], rtol=0, atol=1e-9)
    bb = np.array([[p[:3] for p in m["poses"]] for m in out["backbone"]])[::golden.BACKBONE_EVERY]
    np.testing.assert_allclose(bb, want["backbone"][:, :, :3, 3], rtol=0, atol=1e-9)


def test_bad_messages_are_counted_not_fatal(procs, tmp_path):
    node = procs.cli("ros", "--robot", ROBOT, "--diagnostics-period", "0.2")
    wait_for_line(node.stderr, "ready: node")
    recorder = procs.tool("record", str(tmp_path / "out.json"))
    wait_for_line(recorder.stdout, "recorder ready")
    bad = procs.tool("bad", "--robot", ROBOT, stdin=subprocess.PIPE)
    wait_for_line(bad.stdout, "bad done")
    lines = lines_until(node.stderr, ["std_msgs/msg/String", "malformed message"])
    line = lines["std_msgs/msg/String"]
    assert "/iscr/strings: node /iscr_test_wrong_type publishes" in line or "/iscr/strings: a publisher publishes" in line
    assert "publishes std_msgs/msg/String, expected sensor_msgs/msg/JointState; its messages are ignored" in line
    assert "/iscr/strings: malformed message (8 names but 7 positions) ignored" in lines["malformed message"]
    assert node.poll() is None
    rc, err = stop(node)
    assert rc == 0 and "Traceback" not in err, err
    assert "stopped: 10 messages, 5 estimates" in err and "implausible stamps 1" in err, err
    recorder.send_signal(signal.SIGINT)
    wait_for_line(recorder.stdout, "recorder done")
    bad.stdin.close()
    assert bad.wait(30) == 0
    out = recorded(tmp_path / "out.json")
    assert len(out["tip"]) == 5
    assert all(np.all(np.isfinite(m["cov"])) and np.all(np.isfinite(m["pose"])) for m in out["tip"])
    last = out["diagnostics"][-1][0]
    v = last["values"]
    assert int(v["malformed"]) == 1 and int(v["skipped"]) == 2 + 8 and int(v["rejected"]) >= 1, v
    assert int(v["implausible_stamp"]) == 1 and int(v["restarts"]) == 0, v  # one message cannot blank the node
    assert "std_msgs/msg/String on /iscr/strings" in v["wrong_type_publishers"]
    assert last["level"] == 2  # ERROR while a wrong-type publisher is there
    assert any(m["ns"] == "rejected" and m["text"] == "rejected seg1/s1" for ma in out["markers"] for m in ma)


def test_node_without_rclpy_is_one_line(tmp_path, ros_env):
    (tmp_path / "sitecustomize.py").write_text(
        "import sys\n"
        "class _NoRos:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'rclpy':\n"
        "            raise ImportError('No module named rclpy (blocked for this test)')\n"
        "sys.meta_path.insert(0, _NoRos())\n")
    env = {**ros_env, "PYTHONPATH": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "iscr_fusion", "ros", "--robot", ROBOT], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "rclpy" in lines[0] and "iscr-fusion[ros]" in lines[0] and "/opt/ros/jazzy" in lines[0]
    # the rest of iscr-fusion works without ROS
    r = subprocess.run([sys.executable, "-m", "iscr_fusion", "urdf", "--robot", ROBOT, "--out", str(tmp_path / "r.urdf")],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and (tmp_path / "r.urdf").exists(), r.stderr


@pytest.mark.parametrize("edit,expected", [
    (lambda d: d["chain"][3].update(length=-0.1), "chain[3] (seg1).length: must be > 0"),
    (lambda d: d.update(chain="nope"), "chain: missing or empty"),
])
def test_invalid_robot_is_one_line(tmp_path, ros_env, edit, expected):
    d = yaml.safe_load(open(ROBOT))
    edit(d)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "iscr_fusion", "ros", "--robot", str(bad)], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert expected in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("param,expected", [
    ("gate:=1.5", "parameter gate: must be in (0, 1), got 1.5"),
    ("iterations:=1000", "parameter iterations: must be an integer from 1 to 100, got 1000"),  # as track --iterations
    ("iterations:=10^20", "parameter iterations: expected an integer, got '10^20'"),
    ("gatee:=0.5", "unknown parameter gatee (the node has robot, motion,"),  # a misspelling
])
def test_invalid_ros_parameter_is_one_line(procs, ros_env, param, expected):
    r = subprocess.run([sys.executable, "-m", "iscr_fusion", "ros", "--robot", ROBOT, "--ros-args", "-p", param],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert expected in r.stderr, r.stderr


def test_a_second_node_of_the_same_name_is_warned_about(procs):
    first = procs.cli("ros", "--robot", ROBOT, "--diagnostics-period", "0.2")
    wait_for_line(first.stderr, "ready: node /iscr_fusion")
    second = procs.cli("ros", "--robot", ROBOT, "--diagnostics-period", "0.2")
    wait_for_line(second.stderr, "ready: node /iscr_fusion")
    line = wait_for_line(second.stderr, "other node(s) named /iscr_fusion")
    assert "warning: 1 other node(s) named /iscr_fusion are running" in line and "__node:=NAME" in line
    wait_for_line(first.stderr, "other node(s) named /iscr_fusion")  # the first one sees the second too
    for p in (first, second):
        rc, err = stop(p)
        assert rc == 0 and "Traceback" not in err, err
