"""The outputs opened by the lab's own tools, from the package index (test extras): evo, mcap_ros2, yourdfpy.

* evo's APE on an estimate bag written with ``--with-truth`` equals ``iscr-fusion evaluate``'s tip RMS
  (to 1e-6 m), through evo's Python API and through ``evo_ape``;
* a TUM file from ``iscr-fusion export`` reads back in evo as the bag's tip trajectory;
* ``mcap_ros2`` decodes every message of every mcap the tool writes, with its chunk CRCs checked,
  and the estimate bags carry the marker arrays at a bounded rate;
* a ROS 1 estimate bag numbers its headers per topic (1, 2, ... on each).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.conventions import BAG_MARKER_RATE, EST_MARKERS, EST_TIP, TF, TRUTH_BACKBONE, TRUTH_TIP

pytest.importorskip("evo", reason="evo is a test extra (pip install -e .[test])")
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A simulated recording (mcap), and its EKF estimates with the truth copied in (mcap and ROS 1)."""
    d = tmp_path_factory.mktemp("lab")
    assert main(["simulate", "--robot", ROBOT, "--out", str(d / "rec"), "--duration", "3", "--rate", "20",
                 "--quiet"]) == 0
    assert main(["track", str(d / "rec"), "--robot", ROBOT, "--out", str(d / "est"), "--with-truth", "--quiet"]) == 0
    assert main(["smooth", str(d / "rec"), "--robot", ROBOT, "--out", str(d / "est.bag"), "--with-truth",
                 "--quiet"]) == 0
    return d


def _evaluate_rms_m(est: Path) -> float:
    from iscr_fusion.cli.commands.evaluate import evaluate_bags
    return evaluate_bags(est).tip_position.rms / 1000.0


def _evo_rms_m(est: Path) -> float:
    from evo.core import metrics, sync
    from evo.tools import file_interface
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2
    with (Reader1 if est.suffix == ".bag" else Reader2)(est) as reader:  # what evo_ape bag / bag2 open
        ref = file_interface.read_bag_trajectory(reader, TRUTH_TIP)
        traj = file_interface.read_bag_trajectory(reader, EST_TIP)
    ref, traj = sync.associate_trajectories(ref, traj)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


@pytest.mark.parametrize("name", ["est", "est.bag"])
def test_evo_ape_on_a_with_truth_bag_equals_evaluate(work, name):
    est = work / name
    ours = _evaluate_rms_m(est)
    assert ours > 0
    assert abs(_evo_rms_m(est) - ours) < 1e-6


def test_evo_ape_command_reads_both_storages(work, tmp_path):
    env = dict(os.environ, HOME=str(tmp_path))  # evo writes its settings into ~/.evo
    for name, kind in (("est", "bag2"), ("est.bag", "bag")):
        out = subprocess.run([str(BIN / "evo_ape"), kind, str(work / name), TRUTH_TIP, EST_TIP, "--no_warnings"],
                             capture_output=True, text=True, env=env, timeout=300, check=True).stdout
        rmse = float(next(line.split()[1] for line in out.splitlines() if line.strip().startswith("rmse")))
        assert abs(rmse - _evaluate_rms_m(work / name)) <= 1e-6  # evo prints 6 decimals [m]


def test_with_truth_copies_the_truth_in_the_estimates_window(work):
    from iscr_fusion.io.reader import BagQuery, read_estimates, read_recording
    est = read_estimates(work / "est")
    rec = read_recording(work / "rec", BagQuery.truth_only())
    lo, hi = int(est.t_ns[0]), int(est.t_ns[-1])
    want = {t: T for t, T in rec.truth_tip.items() if lo <= t <= hi}
    assert sorted(est.truth_tip) == sorted(want) and len(want) == len(est.t_ns)
    for t, T in want.items():
        np.testing.assert_array_equal(est.truth_tip[t][:3, 3], T[:3, 3])  # positions copied exactly
        np.testing.assert_allclose(est.truth_tip[t], T, rtol=0, atol=1e-15)  # rotations through quaternions
        np.testing.assert_allclose(est.truth_backbone[t], rec.truth_backbone[t], atol=1e-15)


def test_with_truth_needs_a_simulated_recording(work, tmp_path, capsys):
    """A recording without /iscr/truth/tip has no truth to copy: one error line, and no output is left."""
    from rosbags.highlevel import AnyReader

    from iscr_fusion.io.writer import BagWriter
    bare = tmp_path / "bare"
    with AnyReader([work / "rec"]) as r, BagWriter(bare, "mcap") as w:
        conns = [c for c in r.connections if not c.topic.startswith("/iscr/truth")]
        for c, t, raw in r.messages(connections=conns):
            w.write_raw(c.topic, c.msgtype, raw, t)
    assert main(["track", str(bare), "--robot", ROBOT, "--out", str(tmp_path / "x"), "--with-truth", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/iscr/truth/tip" in err and not (tmp_path / "x").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert main(["track", "--udp", "127.0.0.1:9", "--robot", ROBOT, "--out", str(tmp_path / "y"), "--with-truth"]) == 2
    assert "a live session has none" in capsys.readouterr().err and not (tmp_path / "y").exists()


def test_tum_export_reads_back_in_evo(work, tmp_path, capsys):
    from evo.tools import file_interface

    from iscr_fusion.io.reader import read_estimates
    assert main(["export", str(work / "est"), "--format", "tum", "--out", str(tmp_path / "tip.tum")]) == 0
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "tip.tum"))
    est = read_estimates(work / "est")
    np.testing.assert_allclose(traj.timestamps, est.t_ns / 1e9, rtol=0, atol=5e-7)  # float64 at 1.7e9 s: 0.24 us
    np.testing.assert_allclose(traj.positions_xyz, est.tip[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(np.abs(np.einsum("ki,ki->k", traj.orientations_quat_wxyz,
                                                file_interface.PoseTrajectory3D(
                                                    poses_se3=list(est.tip), timestamps=est.t_ns * 1e-9
                                                ).orientations_quat_wxyz)), 1.0, atol=1e-8)
    # evo's APE from the TUM files of the truth and of the estimate is the bag's
    env = dict(os.environ, HOME=str(tmp_path))
    subprocess.run([str(BIN / "evo_traj"), "bag2", str(work / "est"), TRUTH_TIP, "--save_as_tum", "--no_warnings"],
                   cwd=tmp_path, env=env, check=True, capture_output=True, timeout=300)
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "iscr_truth_tip.tum"))
    from evo.core import metrics, sync
    ref, traj = sync.associate_trajectories(ref, traj)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    assert abs(ape.get_statistic(metrics.StatisticsType.rmse) - _evaluate_rms_m(work / "est")) < 1e-6


def test_csv_export_has_the_tip_its_sigmas_and_the_backbone(work, tmp_path):
    from iscr_fusion.io.reader import read_estimates
    assert main(["export", str(work / "est"), "--format", "csv", "--out", str(tmp_path / "e.csv")]) == 0
    lines = (tmp_path / "e.csv").read_text().splitlines()
    head = lines[0].split(",")
    est = read_estimates(work / "est")
    n = len(est.backbone[0])
    assert head[:11] == ["t_s", "tip_x", "tip_y", "tip_z", "tip_qx", "tip_qy", "tip_qz", "tip_qw", "tip_sx",
                         "tip_sy", "tip_sz"] and len(head) == 11 + 3 * n and head[-1] == f"p{n - 1}_z"
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert table.shape == (len(est.t_ns), len(head))
    np.testing.assert_allclose(table[:, 1:4], est.tip[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(table[:, 8:11], np.sqrt(np.diagonal(est.tip_cov[:, :3, :3], axis1=1, axis2=2)),
                               rtol=1e-8)
    np.testing.assert_allclose(table[:, 11:].reshape(len(est.t_ns), n, 3), np.stack(est.backbone)[:, :, :3, 3],
                               atol=1e-8)
    assert main(["export", str(work / "est"), "--format", "csv", "--out", str(tmp_path / "e.csv")]) == 2  # exists


def _mcaps_written(root: Path) -> list[Path]:
    return sorted(root.rglob("*.mcap"))


def test_mcap_ros2_decodes_every_message_of_every_mcap_written(work, tmp_path):
    """Every command that writes mcap: simulate, track (streamed and held), smooth (batch and fixed-lag), static,
    with and without the truth copied in; each message decoded by mcap_ros2, each chunk's CRC checked."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    rec = work / "rec"
    runs = [["track", "--rrd", str(tmp_path / "t.rrd")], ["smooth"], ["smooth", "--window", "0.5"],
            ["static", "--with-truth"]]
    for k, extra in enumerate(runs):
        assert main([extra[0], str(rec), "--robot", ROBOT, "--out", str(tmp_path / f"o{k}"), "--quiet",
                     *extra[1:]]) == 0
    files = _mcaps_written(work) + _mcaps_written(tmp_path)
    assert len(files) == 2 + len(runs)
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            counts = {c.topic: summary.statistics.channel_message_counts.get(i, 0)
                      for i, c in summary.channels.items()}
        decoded = {t: 0 for t in counts}
        with open(f, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, msg in reader.iter_decoded_messages():
                assert msg is not None
                decoded[channel.topic] += 1
        assert decoded == counts and sum(counts.values()) > 0, f
        if EST_TIP in counts:  # an estimate bag: markers at most BAG_MARKER_RATE per second of stamp time
            n, span = counts[EST_TIP], 3.0
            assert 0 < counts[EST_MARKERS] <= span * BAG_MARKER_RATE + 1 and counts[EST_MARKERS] < n
            assert counts[TF] == n


def test_estimate_markers_show_the_ellipsoids_of_the_covariances(work):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from iscr_fusion.io.reader import read_estimates
    from iscr_fusion.kinematics.markers import ellipsoids
    est = read_estimates(work / "est")
    by_t = {int(t): k for k, t in enumerate(est.t_ns)}
    with open(next((work / "est").glob("*.mcap")), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        arrays = [(m.log_time, ma) for _s, _c, m, ma in reader.iter_decoded_messages(topics=[EST_MARKERS])]
    assert arrays
    for t, ma in arrays:
        k = by_t[t]
        ns = {}
        for m in ma.markers:
            ns.setdefault(m.ns, []).append(m)
            assert m.header.frame_id == "base" and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
        assert set(ns) == {"backbone", "ellipsoids", "tip", "strings"}
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in ns["backbone"][0].points], est.backbone[k][:, :3, 3])
        tip = ns["tip"][0]
        axes, _ = ellipsoids(est.tip_cov[k][None, :3, :3], 2.0)
        np.testing.assert_allclose([tip.scale.x, tip.scale.y, tip.scale.z], axes[0], rtol=1e-9)
        assert len(ns["ellipsoids"]) > 2 and all(e.scale.x > 0 for e in ns["ellipsoids"])
    gaps = np.diff([t for t, _ in arrays])
    assert gaps.min() >= 1e9 / BAG_MARKER_RATE - 1


def test_ros1_estimate_bag_numbers_headers_per_topic(work):
    from rosbags.highlevel import AnyReader
    seqs: dict[str, list[int]] = {}
    with AnyReader([work / "est.bag"]) as r:
        for conn, _t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            header = getattr(msg, "header", None)
            if header is None and conn.topic == TF:
                header = msg.transforms[0].header
            if header is None and conn.topic == EST_MARKERS:  # one header shared by the array's markers
                assert len({(m.header.seq, m.header.stamp.sec) for m in msg.markers}) == 1
                header = msg.markers[0].header
            if header is not None:
                seqs.setdefault(conn.topic, []).append(int(header.seq))
        md5 = {c.topic: c.digest for c in r.connections}
    assert {EST_TIP, "/iscr/estimate/backbone", TRUTH_TIP, TRUTH_BACKBONE, EST_MARKERS} <= set(seqs)
    for topic, s in seqs.items():
        if topic == TF:  # one header per transform: numbered on along the topic
            k = len(s) and (s[1] - s[0])
            assert s == list(range(1, k * len(s) + 1, k)), topic
        else:
            assert s == list(range(1, len(s) + 1)), topic
    # the standard ROS 1 md5sums (what rosbag and RViz check)
    assert md5[EST_MARKERS] == "d155b9ce5188fbaf89745847fd5882d7"
    assert md5[EST_TIP] == "953b798c0f514ff060a53a3498ce6246"


# ----------------------------------------------------------------------------- the URDF


@pytest.mark.parametrize("robot", ["iscr", "iscr_designed", "single_segment"])
def test_urdf_round_trips_through_rosparam_yaml_quoting(robot):
    """``rosparam set /robot_description "$(cat robot.urdf)"`` parses the text as YAML: the URDF must come
    back as one string that is the same XML (its line breaks folded into spaces)."""
    import xml.etree.ElementTree as ET

    import yaml

    from helpers import ROBOTS
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.kinematics.urdf import urdf_xml
    text = urdf_xml(Robot.from_yaml(ROBOTS / f"{robot}.yaml"))
    value = yaml.safe_load(text)
    assert isinstance(value, str)

    def canonical(el: ET.Element) -> tuple:
        return el.tag, sorted(el.attrib.items()), (el.text or "").strip(), [canonical(c) for c in el]
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    folded = ET.fromstring(value, parser=parser)
    assert canonical(folded) == canonical(ET.fromstring(text, parser=ET.XMLParser(
        target=ET.TreeBuilder(insert_comments=True))))
    comments = [c.text for c in folded.iter() if c.tag is ET.Comment]
    assert comments and not any(": " in c or " #" in c for c in comments)


def test_urdf_loads_in_yourdfpy_with_an_inertial_per_link(tmp_path):
    """yourdfpy (the test extra) loads the URDF; every link has a positive mass and a positive-definite
    inertia; the disk links of a segment weigh its rod, ``rho A (L + thickness)``, from the description's
    ``rod`` when given, else the documented default."""
    yourdfpy = pytest.importorskip("yourdfpy")
    import yaml

    from helpers import ROBOTS
    from iscr_fusion.kinematics.robot import Robot
    from iscr_fusion.kinematics.urdf import DEFAULT_ROD_AREA, DEFAULT_ROD_DENSITY, DISK_THICKNESS, FrameTree, urdf_xml
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    segs = [e for e in d["chain"] if e["type"] == "continuum"]
    segs[0]["rod"] = {"density": 6450.0, "area": 2.0e-6}  # a nitinol rod on the first segment only
    robot = Robot.from_dict(d)
    (tmp_path / "r.urdf").write_text(urdf_xml(robot))
    urdf = yourdfpy.URDF.load(str(tmp_path / "r.urdf"), build_scene_graph=True, load_meshes=False)
    tree = FrameTree(robot)
    assert [link.name for link in urdf.robot.links] == tree.names
    for link in urdf.robot.links:
        assert link.inertial is not None and link.inertial.mass > 0, link.name
        assert np.all(np.linalg.eigvalsh(link.inertial.inertia) > 0), link.name
    for seg, (rho, area) in zip(segs, [(6450.0, 2.0e-6), (DEFAULT_ROD_DENSITY, DEFAULT_ROD_AREA)]):
        m = sum(link.inertial.mass for link in urdf.robot.links if link.name.startswith(f"{seg['name']}_disk"))
        assert m == pytest.approx(rho * area * (seg["length"] + DISK_THICKNESS), rel=1e-12)
    assert len(urdf.actuated_joint_names) >= len(robot.joints)
