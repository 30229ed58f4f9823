"""The command line: every subcommand end to end, errors as one line with exit status 2."""
from __future__ import annotations

import hashlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import ROBOT, ROOT, wait_for_line
from iscr_fusion.cli import main
from iscr_fusion.io.bags import read_estimates, read_for_robot
from iscr_fusion.io.udp import recording_packets, send_packets
from iscr_fusion.kinematics.robot import Robot

EXE = str(Path(sys.executable).parent / "iscr-fusion")


def digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if f.is_file():
            h.update(f.name.encode()); h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    assert main(["simulate", "--robot", ROBOT, "--out", str(d / "in"), "--duration", "1", "--rate", "20",
                 "--quiet", "--outlier-rate", "0.01"]) == 0
    return d / "in"


@pytest.mark.parametrize("cmd,extra", [("track", []), ("track", ["--motion", "constant_velocity", "--iterations", "2"]),
                                       ("smooth", []), ("smooth", ["--robust", "cauchy"]), ("smooth", ["--window", "0.5"]),
                                       ("static", [])])
def test_estimators_write_section_4_bags(bag, tmp_path, cmd, extra, capsys):
    before = digest(bag)
    out = tmp_path / "est"
    assert main([cmd, str(bag), "--robot", ROBOT, "--out", str(out), "--rrd", str(tmp_path / "r.rrd")] + extra) == 0
    text = capsys.readouterr().out
    assert "estimates from" in text and f"wrote {out}" in text
    assert digest(bag) == before  # the input is never written to
    est = read_estimates(out)
    assert len(est.t_ns) == 21
    assert np.all(np.linalg.eigvalsh(est.tip_cov) > 0)
    assert est.backbone[0].shape == (42, 4, 4)
    assert (tmp_path / "r.rrd").stat().st_size > 1000
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
    assert main([cmd, str(bag), "--robot", ROBOT, "--out", str(tmp_path / "o2"), "--rrd", str(tmp_path / "r.rrd"),
                 "--quiet"]) == 2  # an existing .rrd is an output too
    assert "r.rrd: exists already" in capsys.readouterr().err and not (tmp_path / "o2").exists()
    # refuses to overwrite, then --force
    assert main([cmd, str(bag), "--robot", ROBOT, "--out", str(out), "--quiet"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main([cmd, str(bag), "--robot", ROBOT, "--out", str(out), "--quiet", "--force"]) == 0


def run(*args):
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=120)


def test_bad_input_is_one_line_and_status_2(bag, tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "metadata.yaml").write_text((bag / "metadata.yaml").read_text())
    (cut / "in.mcap").write_bytes((bag / "in.mcap").read_bytes()[:5000])
    bad_yaml = tmp_path / "r.yaml"
    bad_yaml.write_text("chain:\n  - {type: continuum, name: s, length: 0.2, modes: [1, 1, 1], strings: [{name: a, routing: nope, sigma: 1}]}\n")
    cases = [
        ("track", str(tmp_path / "missing"), "--robot", ROBOT, "--out", str(tmp_path / "o1")),
        ("smooth", str(junk), "--robot", ROBOT, "--out", str(tmp_path / "o2")),
        ("track", str(cut), "--robot", ROBOT, "--out", str(tmp_path / "o3")),
        ("smooth", str(bag), "--robot", str(bad_yaml), "--out", str(tmp_path / "o4")),
        ("track", str(bag), "--robot", ROBOT, "--out", str(bag)),
        ("simulate", "--robot", ROBOT, "--out", str(tmp_path / "o5"), "--rate", "zero"),
        ("simulate", "--robot", ROBOT, "--out", str(tmp_path / "o6"), "--scenario", str(bad_yaml)),
        ("evaluate", str(bag)),
        ("track", "--udp", "nonsense", "--robot", ROBOT),
        ("frobnicate",),
    ]
    for c in cases:
        r = run(*c)
        assert r.returncode == 2, (c, r.stdout, r.stderr)
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, (c, r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut", "junk.bag", "r.yaml"]  # nothing half-written


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_track_udp_command(bag, tmp_path):
    robot = Robot.from_yaml(ROBOT)
    rec = read_for_robot(bag, robot)
    packets = recording_packets(robot, rec.measurements)
    port = free_port()
    p = subprocess.Popen([EXE, "track", "--udp", f"127.0.0.1:{port}", "--robot", ROBOT, "--out", str(tmp_path / "live"),
                          "--max-packets", str(len(packets) + 2), "--idle-timeout", "20", "--rrd", str(tmp_path / "live.rrd")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_line(p.stderr, "listening on")  # the receiver is ready
    send_packets([b"garbage"] + packets[:5] + [b"ISCR\x09" + packets[0][5:]] + packets[5:], "127.0.0.1", port)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert "malformed 2" in out
    assert main(["track", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "replay"), "--quiet"]) == 0
    a, b = read_estimates(tmp_path / "live"), read_estimates(tmp_path / "replay")
    assert a.t_ns.tolist() == b.t_ns.tolist()
    assert np.allclose(a.tip, b.tip, atol=1e-12) and np.allclose(a.tip_cov, b.tip_cov, rtol=1e-9, atol=1e-18)
    v = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(tmp_path / "live.rrd")],
                       capture_output=True, text=True)
    assert v.returncode == 0, v.stderr


def test_track_udp_stops_cleanly_on_ctrl_c(bag, tmp_path):
    import signal
    robot = Robot.from_yaml(ROBOT)
    packets = recording_packets(robot, read_for_robot(bag, robot).measurements)
    port = free_port()
    p = subprocess.Popen([EXE, "track", "--udp", f"127.0.0.1:{port}", "--robot", ROBOT, "--out", str(tmp_path / "live")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_line(p.stderr, "listening on")
    send_packets(packets[:20], "127.0.0.1", port)
    wait_for_line(p.stderr, "live: 20 packets")  # every packet arrived and was fused
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert "interrupted; writing outputs" in err and "Traceback" not in err
    est = read_estimates(tmp_path / "live")  # complete, readable output
    assert len(est.t_ns) == 10


def test_shipped_sample_bags(tmp_path):
    for robot_name, bag_name in (("iscr", "iscr_tip_load"), ("single_segment", "single_segment_pushes")):
        path = ROOT / "datasets" / "bags" / bag_name
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        assert size < 2 * 1024 * 1024
        robot = str(ROOT / "datasets" / "robots" / f"{robot_name}.yaml")
        assert main(["smooth", str(path), "--robot", robot, "--out", str(tmp_path / bag_name), "--quiet"]) == 0
        assert main(["evaluate", str(tmp_path / bag_name), "--truth", str(path)]) == 0


def test_summary_and_help(capsys):
    assert main(["summary", "--robot", ROBOT]) == 0
    assert "state size 13" in capsys.readouterr().out
    for cmd in ("simulate", "track", "smooth", "analyze", "evaluate", "demo"):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
        assert "usage:" in capsys.readouterr().out


def test_connect_to_a_viewer_or_fail_fast(bag, tmp_path):
    r = run("track", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "x"), "--connect",
            f"rerun+http://127.0.0.1:{free_port()}/proxy")
    assert r.returncode == 2 and "cannot reach the rerun viewer" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "x").exists()
    port = free_port()
    # the rerun entry point is a Python launcher running the viewer binary as its child: in a session of
    # its own, so that killing the group ends both (killing the launcher alone leaves the server running)
    server = subprocess.Popen([str(Path(sys.executable).parent / "rerun"), "--serve-grpc", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 20
        while time.time() < deadline:  # wait for the headless server to listen
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.2)
        r = run("smooth", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "y"), "--quiet",
                "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
        assert r.returncode == 0, r.stderr
        assert (tmp_path / "y" / "metadata.yaml").exists()
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(10)


def test_spawn_without_a_display_is_refused_at_once(bag, tmp_path):
    import os
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    t0 = time.time()
    r = subprocess.run([EXE, "track", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "x"), "--spawn"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "--spawn needs a display" in r.stderr and r.stderr.count("\n") == 1
    assert time.time() - t0 < 30 and not (tmp_path / "x").exists()
