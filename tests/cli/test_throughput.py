"""Throughput features of the commands: only the topics used are read, streamed runs equal held
ones in bounded memory, and many recordings in parallel equal one at a time."""
from __future__ import annotations

import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.conventions import EST_BACKBONE, EST_STATE, EST_TIP, TRUTH_BACKBONE, TRUTH_STATE, TRUTH_TIP
from iscr_fusion.io import reader, wire
from iscr_fusion.io.reader import BagQuery, read_estimates, read_for_robot
from iscr_fusion.io.stream import MeasurementStream, stream_for_robot
from iscr_fusion.kinematics.robot import Robot


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tp")
    for i in range(3):
        assert main(["simulate", "--robot", ROBOT, "--out", str(d / f"r{i}"), "--duration", "1.5", "--rate", "20",
                     "--seed", str(i), "--quiet"]) == 0
    return d


def raw(path):
    """Every message of a bag: (topic, receive time, bytes)."""
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        return [(c.topic, t, bytes(data)) for c, t, data in r.messages()]


def spy(monkeypatch):
    """Count, by topic, the messages the bag reader iterates and decodes, and every rosbags deserialisation."""
    seen: dict[str, int] = {}
    decoded: dict[str, int] = {}
    deser: list[str] = []
    messages = AnyReader.messages
    decode = reader.Decoder.decode

    def counting_messages(self, connections=(), *a, **k):
        for conn, t, data in messages(self, connections, *a, **k):
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            yield conn, t, data

    def counting_decode(self, kind, conn, t_bag, data):
        decoded[conn.topic] = decoded.get(conn.topic, 0) + 1
        return decode(self, kind, conn, t_bag, data)

    def counting_deserialize(self, data, typename):
        deser.append(typename)
        raise AssertionError("rosbags deserialised a message the numpy decoder reads")

    monkeypatch.setattr(AnyReader, "messages", counting_messages)
    monkeypatch.setattr(reader.Decoder, "decode", counting_decode)
    monkeypatch.setattr(AnyReader, "deserialize", counting_deserialize)
    return seen, decoded, deser


@pytest.mark.parametrize("cmd", [["track"], ["smooth"], ["smooth", "--window", "0.5"], ["static"]])
def test_commands_never_deserialise_the_truth_topics(recs, tmp_path, monkeypatch, cmd):
    topics = {c for c, _, _ in raw(recs / "r0")}
    assert {TRUTH_TIP, TRUTH_BACKBONE, TRUTH_STATE} <= topics  # the recording has its truth
    seen, decoded, deser = spy(monkeypatch)
    assert main([cmd[0], str(recs / "r0"), "--robot", ROBOT, "--out", str(tmp_path / "o"), "--quiet", *cmd[1:]]) == 0
    assert set(seen) == set(decoded) == {"/iscr/strings", "/joint_states"}, (seen, decoded)
    assert seen["/iscr/strings"] == 31 and not deser
    # evaluate is the command that reads the truth (and only the truth of the recording)
    seen.clear()
    decoded.clear()
    assert main(["evaluate", str(tmp_path / "o"), "--truth", str(recs / "r0"), "--json"]) == 0
    assert TRUTH_TIP in seen and TRUTH_BACKBONE in seen and "/iscr/strings" not in seen and TRUTH_STATE not in seen


def test_the_truth_is_read_to_draw_it(recs, tmp_path, monkeypatch):
    seen, _, _ = spy(monkeypatch)
    assert main(["track", str(recs / "r0"), "--robot", ROBOT, "--out", str(tmp_path / "o"), "--rrd",
                 str(tmp_path / "x.rrd"), "--quiet"]) == 0
    assert TRUTH_BACKBONE in seen


def test_streamed_track_equals_the_held_run(recs, tmp_path):
    """track streams (read, track, write in one pass); with --rrd it holds the run: same bytes."""
    assert main(["track", str(recs / "r1"), "--robot", ROBOT, "--out", str(tmp_path / "s"), "--quiet"]) == 0
    assert main(["track", str(recs / "r1"), "--robot", ROBOT, "--out", str(tmp_path / "h"), "--rrd",
                 str(tmp_path / "h.rrd"), "--quiet"]) == 0
    assert raw(tmp_path / "s") == raw(tmp_path / "h")


def test_streamed_fixed_lag_equals_the_held_one(recs):
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.types import RunResult
    robot = Robot.from_yaml(ROBOT)
    held = Smoother(robot).smooth_incremental(read_for_robot(recs / "r2", robot).measurements, 0.4)
    out = RunResult("x", [], [], [], robot.state_size, [])
    with stream_for_robot(recs / "r2", robot) as s:
        streamed = list(Smoother(robot).smooth_stream(s, 0.4, out))
    assert [e.t_ns for e in streamed] == held.t_ns and out.n_estimates == len(held.t_ns)
    assert np.array_equal(np.array([e.mean for e in streamed]), np.array(held.means))
    assert np.array_equal(np.array([e.cov for e in streamed]), np.array(held.covs))


def test_stream_puts_messages_in_stamp_order_within_its_window(iscr, tmp_path):
    from iscr_fusion.io.writer import BagWriter
    with BagWriter(tmp_path / "b") as w:
        for k, st in enumerate([3, 4, 5, 1, 2]):  # received in this order, stamps in seconds
            w.write("/iscr/strings", w.joint_state(st * 10**9, ["seg1/s1"], [0.1 * k]), (10 + k) * 10**9)
    with stream_for_robot(tmp_path / "b", iscr) as s:
        assert [m.t_ns // 10**9 for m in s] == [1, 2, 3, 4, 5]
    with MeasurementStream(tmp_path / "b", BagQuery(iscr.sensor_names), reorder=1) as s:  # a window of one message
        assert [m.t_ns // 10**9 for m in s] == [3, 4, 1, 2, 5]  # later than the window: passed on late
        assert s.n_messages == 5 and s.n_strings == 5


def synthetic(path, robot, seconds):
    """A recording without truth topics: strings and joints messages at 50 Hz (a straight robot)."""
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    from iscr_fusion.io.writer import BagWriter
    suite = SensorSuite(StateLayout(robot))
    rng = np.random.default_rng(1)
    s_names, j_names = robot.string_names, robot.joint_names + robot.tendon_names
    sig = {n: s for m in suite.models for n, s in zip(m.names, m.sigma)}
    with BagWriter(path) as w:
        for k in range(seconds * 50):
            t = 10**18 + k * 20_000_000
            for topic, names in ((robot.topics["strings"], s_names), (robot.topics["joints"], j_names)):
                w.write_raw(topic, wire.JOINT_STATE, wire.encode_joint_state(
                    t, "base", names, rng.normal(size=len(names)) * [sig[n] for n in names], False), t)


def test_track_memory_does_not_grow_with_the_recording(tmp_path):
    """Reading, tracking, propagating and writing in one pass: the peak of Python allocations for a
    recording 4x as long stays within 1.3x (the estimates are written, never held)."""
    from iscr_fusion.cli.commands.track import TrackOptions, run_one
    from iscr_fusion.cli.parser import build_parser
    robot = Robot.from_yaml(ROBOT)
    peaks = {}
    for seconds in (10, 40):
        synthetic(tmp_path / f"r{seconds}", robot, seconds)
        args = build_parser().parse_args(["track", str(tmp_path / f"r{seconds}"), "--robot", ROBOT, "--out",
                                          str(tmp_path / f"o{seconds}"), "--quiet"])
        opts = TrackOptions.from_args(args)
        run_one(opts.for_input(args.bags[0], None, True))  # warm: caches and compiled kernels are not the recording's
        opts = opts.for_input(args.bags[0], tmp_path / f"o{seconds}b", False)
        tracemalloc.start()
        report = run_one(opts)
        peaks[seconds] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert report.written == seconds * 50 and report.res.estimate_count == seconds * 50
        assert not report.res.means and not report.res.nis  # nothing per estimate is kept
    assert peaks[40] < 1.3 * peaks[10], peaks
    assert len(read_estimates(tmp_path / "o40b").t_ns) == 2000


def test_jobs_2_gives_the_outputs_of_one_at_a_time(recs, tmp_path, capsys):
    """Several recordings: --jobs 2 (two processes) writes what --jobs 1 writes; a damaged
    recording is reported in the table without stopping the others (exit status 2)."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("not: a bag\n")
    inputs = [str(recs / "r0"), str(bad), str(recs / "r1"), str(recs / "r2")]
    for cmd, extra in (("smooth", []), ("track", ["--motion", "constant_velocity"])):
        for jobs in ("1", "2"):
            code = main([cmd, *inputs, "--robot", ROBOT, "--out-dir", str(tmp_path / f"{cmd}{jobs}"), "--jobs", jobs,
                         "--quiet", *extra])
            assert code == 2
            out, err = capsys.readouterr()
            assert "3 of 4 inputs done" in out and "bad" in err and err.count("error:") == 1
            lines = [ln for ln in out.splitlines() if ln.startswith(str(recs))]
            assert len(lines) == 3 and all(" ok " in ln for ln in lines), out
        for name in ("r0", "r1", "r2"):
            one, two = raw(tmp_path / f"{cmd}1" / name), raw(tmp_path / f"{cmd}2" / name)
            assert one == two and len([r for r in one if r[0] in (EST_TIP, EST_BACKBONE, EST_STATE)]) == 3 * 31
        assert not (tmp_path / f"{cmd}1" / "bad").exists()
        single = tmp_path / f"{cmd}_single"
        assert main([cmd, str(recs / "r1"), "--robot", ROBOT, "--out", str(single), "--quiet", *extra]) == 0
        assert raw(single) == raw(tmp_path / f"{cmd}1" / "r1")  # the single-recording form, as before
    assert main(["evaluate", str(tmp_path / "smooth1" / "r0"), str(tmp_path / "smooth2" / "r0"), "--truth",
                 str(recs / "r0"), "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert out.count(" ok ") == 2 and "tip RMS [mm]" in out
    rows = [ln.split() for ln in out.splitlines() if " ok " in ln]
    assert rows[0][2:] [:3] == rows[1][2:][:3]  # the same estimates, the same metrics


def test_several_inputs_need_out_dir_and_one_viewer_input(recs, tmp_path, capsys):
    two = [str(recs / "r0"), str(recs / "r1")]
    assert main(["track", *two, "--robot", ROBOT, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "--out-dir" in capsys.readouterr().err
    assert main(["smooth", *two, "--robot", ROBOT, "--quiet"]) == 2
    assert "--out-dir" in capsys.readouterr().err
    assert main(["smooth", *two, "--robot", ROBOT, "--out-dir", str(tmp_path / "d"), "--rrd", str(tmp_path / "x.rrd"),
                 "--quiet"]) == 2
    assert "one input at a time" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "o").exists()


def test_local_cluster_workers_get_one_blas_thread_and_the_environment_is_kept(monkeypatch):
    """--jobs N > 1: the local Dask cluster's workers see OPENBLAS_NUM_THREADS=1 (N processes already
    fill the cores); a value the user set is kept, and this process's environment is unchanged."""
    import os

    from iscr_fusion.parallel import WORKER_THREAD_VARIABLES, Engine, run_tasks
    for k in WORKER_THREAD_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    seen = run_tasks(os.getenv, [("OPENBLAS_NUM_THREADS",), ("MKL_NUM_THREADS",)], Engine(jobs=2))
    assert seen == ["1", "3"]
    assert "OPENBLAS_NUM_THREADS" not in os.environ and "OMP_NUM_THREADS" not in os.environ
    assert os.environ["MKL_NUM_THREADS"] == "3"


def modules_after(argv: list[str]) -> set[str]:
    """Every module imported by a fresh interpreter that ran ``iscr-fusion ARGV``."""
    code = f"import sys\nfrom iscr_fusion.cli import main\nassert main({argv!r}) == 0\nprint(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=600).stdout
    return set(out.split())


def test_track_imports_only_what_it_uses(recs, tmp_path):
    """track (streamed) imports no gtsam, matplotlib or rerun, and no type store of rosbags' (the bag
    carries its message definitions, the writer holds the types it writes); without --out no URDF
    tree or /tf writer; rerun only with --rrd."""
    def heavy(mods: set[str]) -> set[str]:
        return {m.split(".")[0] for m in mods} & {"gtsam", "matplotlib", "rerun"}

    stores = {"rosbags.typesys.stores.ros2_humble", "rosbags.typesys.stores.ros1_noetic"}
    track = ["track", str(recs / "r0"), "--robot", ROBOT, "--quiet"]
    bare = modules_after(track)
    assert not heavy(bare) and not bare & stores
    assert "iscr_fusion.estimation.tracker" in bare and "iscr_fusion.kinematics.urdf" not in bare
    written = modules_after(track + ["--out", str(tmp_path / "o")])
    assert not heavy(written) and not written & stores and "iscr_fusion.io.tf" in written
    drawn = modules_after(track + ["--rrd", str(tmp_path / "o.rrd")])
    assert heavy(drawn) == {"rerun"}
