"""Every row of issue 15's table through the real CLI (a subprocess under a 2 GB address-space
limit and a 60 s timeout, on a 10 s recording): the exit status, the one-line message, every
input's bytes unchanged (a hash of the whole tree), no partial output and no traceback.

To cover a new command, add its cases to ``CASES`` (a row label, the arguments run in a fresh
copy of the workspace of ``reliability.build_workspace``, the status, a regex of the message and
the outputs a successful run leaves).
"""
from __future__ import annotations

import os
import re
import stat
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from reliability import (
    EXE,
    TIME_LIMIT_S,
    fresh_copy,
    leftovers,
    limits,
    run_cli,
    tracebacks,
    tree_digest,
)

UDP = ("track", "--udp", "127.0.0.1:0", "--robot", "r.yaml", "--idle-timeout", "5", "--quiet")
"""A live session that would end by itself if a check let it start (it must not start)."""
TRACK = ("track", "rec", "--robot", "r.yaml", "--quiet")
R = ("--robot", "r.yaml")


@dataclass(frozen=True)
class Case:
    """One command and what it must do (see the module docstring)."""

    id: str
    row: str
    args: tuple[str, ...]
    status: int
    message: str
    outputs: tuple[str, ...] = ()
    setup: str | None = None
    fsize: int | None = None
    pipe_closed: bool = False


def cases() -> list[Case]:
    ro = "/sys/kernel" if os.geteuid() == 0 else "readonly"  # root writes into any folder it may chmod
    force = "--force destroys inputs"
    same = "one output replaces another"
    live = "live UDP sessions lost"
    atomic = "outputs not all-or-nothing"
    wrong = "silently wrong results"
    tb = "tracebacks (exit 1)"
    hang = "hangs"
    back = "outputs it cannot read back"
    nonsense = "quietly accepted nonsense"
    bound = r"chain\[3\] \(seg1\)"
    return [
        Case("out_is_parent_of_input", force, ("track", "proj/rec", *R, "--out", "proj", "--force", "--quiet"), 2,
             r"proj: --out contains the input bag \(proj/rec\); not replaced"),
        Case("out_is_bag_file_inside_input", force, (*TRACK, "--out", "rec/rec.mcap", "--force"), 2,
             r"--out lies inside the input bag \(rec\)"),
        Case("out_is_input_metadata", force, (*TRACK, "--out", "rec/metadata.yaml", "--force"), 2,
             r"--out lies inside the input bag"),
        Case("rrd_is_ros1_input", force, ("track", "rec.bag", *R, "--out", "o", "--rrd", "rec.bag", "--force"), 2,
             r"--rrd would replace the input bag \(rec.bag\)"),
        Case("simulate_out_is_robot", force, ("simulate", *R, "--out", "r.yaml", "--force", "--quiet"), 2,
             r"--out would replace the robot description"),
        Case("track_out_is_robot", force, (*TRACK, "--out", "r.yaml", "--force"), 2,
             r"--out would replace the robot description"),
        Case("udp_out_is_robot", force, (*UDP, "--out", "r.yaml", "--force"), 2,
             r"--out would replace the robot description"),
        Case("simulate_out_is_scenario", force, ("simulate", *R, "--scenario", "sc.yaml", "--out", "sc.yaml",
                                                  "--force", "--quiet"), 2, r"--out would replace the scenario"),
        Case("force_on_any_folder", force, (*TRACK, "--out", "anydir", "--force"), 2,
             r"anydir: is a folder that is not an earlier iscr-fusion output.*not replaced"),
        Case("force_on_a_device", force, (*TRACK, "--out", "dev", "--force"), 2,
             r"dev: is a (character device|FIFO); not replaced", setup="device"),
        Case("out_inside_input", force, (*TRACK, "--out", "rec/est"), 2, r"rec/est: --out lies inside the input bag"),
        Case("plots_inside_input", force, ("evaluate", "est_old", "--truth", "rec", "--plots", "rec"), 2,
             r"--plots lies inside the truth bag"),
        Case("tune_out_inside_input", force, ("tune", "rec", *R, "--out", "rec/tuned.yaml", "--quiet"), 2,
             r"rec/tuned.yaml: --out lies inside the input bag \(rec\)"),
        Case("design_plot_is_out", same, ("design", *R, "--out", "d.png", "--plot", "d.png", "--quiet"), 2,
             r"d.png: --plot and --out name the same path"),
        Case("urdf_force_on_any_folder", force, ("urdf", *R, "--out", "anydir", "--force"), 2,
             r"anydir: is a folder that is not an earlier iscr-fusion output.*not replaced"),
        Case("force_replaces_earlier_estimate_bag", force, (*TRACK, "--out", "est_old", "--force"), 0, r"",
             outputs=("est_old",)),
        Case("force_replaces_a_regular_file", force, ("simulate", *R, "--out", "file.bag", "--duration", "1",
                                                       "--force", "--quiet"), 0, r"", outputs=("file.bag",)),
        Case("out_and_rrd_same_ros1", same, (*TRACK, "--out", "e.bag", "--rrd", "e.bag", "--storage", "ros1"), 2,
             r"e.bag: --rrd and --out name the same path"),
        Case("out_and_rrd_same_mcap", same, (*TRACK, "--out", "e", "--rrd", "e"), 2, r"--rrd and --out name the same"),
        Case("rrd_inside_out", same, (*TRACK, "--out", "e", "--rrd", "e/e.rrd"), 2, r"--rrd lies inside --out"),
        Case("udp_missing_out_folder", live, (*UDP, "--out", "nowhere/live"), 2,
             r"nowhere: cannot write --out there \(no such directory\)"),
        Case("udp_points_per_segment_0", live, (*UDP, "--out", "live", "--points-per-segment", "0"), 2,
             r"--points-per-segment: must be an integer from 2 to 1000"),
        Case("udp_rrd_is_a_folder", live, (*UDP, "--out", "live", "--rrd", "anydir", "--force"), 2,
             r"anydir: is a folder that is not an earlier iscr-fusion output"),
        Case("udp_journal_of_a_crashed_session", live, (*UDP, "--out", "live", "--journal", "r.yaml"), 2,
             r"--journal would replace the robot description"),
        Case("rrd_cut_short_by_a_full_disk", atomic, (*TRACK, "--out", "e", "--rrd", "e.rrd"), 2,
             r"cannot write the outputs \(File too large\); nothing written", fsize=700_000),
        Case("bag_cut_short_by_a_full_disk", atomic, (*TRACK, "--out", "e", "--rrd", "e.rrd"), 2,
             r"cannot write the outputs \(File too large\); nothing written", fsize=100_000),
        Case("static_on_a_1e300_reading", wrong, ("static", "big", *R, "--out", "s"), 0,
             r"1 readings beyond their geometric bound \(dropped\)", outputs=("s",)),
        Case("stamps_backwards", wrong, ("track", "back", *R, "--out", "t"), 0,
             r"\d+ messages stamped before the previous one of their topic", outputs=("t",)),
        Case("stamps_all_equal", wrong, ("smooth", "equal", *R, "--out", "t"), 0,
             r"\d+ messages repeating an earlier stamp of their topic \(dropped\)", outputs=("t",)),
        Case("every_name_unknown", wrong, ("track", "unknown", *R, "--out", "t"), 2,
             r"unknown: no usable reading for iscr \(\d+ with unknown names such as"),
        Case("strings_topic_of_another_type", tb, ("track", "bad_strings", *R, "--out", "t"), 2,
             r"topic /iscr/strings carries std_msgs/msg/String, expected sensor_msgs/msg/JointState"),
        Case("joints_topic_of_another_type", tb, ("smooth", "bad_joints", *R, "--out", "t"), 2,
             r"topic /joint_states carries geometry_msgs/msg/PoseStamped, expected sensor_msgs/msg/JointState"),
        Case("binary_yaml", tb, ("track", "rec", "--robot", "binary.yaml", "--out", "t"), 2,
             r"binary.yaml: (not UTF-8 text|not valid YAML)"),
        Case("deep_yaml", tb, ("simulate", "--robot", "deep.yaml", "--out", "t"), 2, r"nested too deeply"),
        Case("length_1e308", tb, ("summary", "--robot", "length_1e308.yaml"), 2,
             bound + r"\.length: must be > 0.0001 and <= 100 m, got 1e\+308"),
        Case("turns_1e12", tb, ("simulate", "--robot", "turns_1e12.yaml", "--out", "t"), 2,
             bound + r"\.strings\[1\] \(seg1/s2\)\.turns: must be within \+-100 revolutions"),
        Case("radius_1e300", tb, ("summary", "--robot", "radius_1e300.yaml"), 2, r"\.radius: must be > 1e-06 and <= 1 m"),
        Case("sigma_1e300", tb, ("summary", "--robot", "sigma_1e300.yaml"), 2, r"\.sigma: must be > 1e-09 and <= 1 m"),
        Case("prior_1e300", tb, ("summary", "--robot", "prior_1e300.yaml"), 2, bound + r"\.prior_sigma\[0\]: must be"),
        Case("process_1e300", tb, ("summary", "--robot", "process_1e300.yaml"), 2, r"\(seg2\)\.process_sigma\[1\]"),
        Case("magnus_steps_1e9", tb, ("analyze", "--robot", "magnus_steps_1e9.yaml"), 2,
             bound + r"\.magnus_steps: must be <= 1024, got 1000000000"),
        Case("quadrature_order_1e8", tb, ("track", "rec", "--robot", "quadrature_order_1e8.yaml", "--out", "t"), 2,
             bound + r"\.quadrature_order: must be <= 64"),
        Case("negative_stamps", tb, ("track", "negstamp", *R, "--out", "t"), 0,
             r"\d+ messages stamped outside \[0, 2\^31 s\) \(dropped\)", outputs=("t",)),
        Case("bag_symlink_loop", tb, ("track", "loop", *R, "--out", "t"), 2, r"loop: cannot read input bag"),
        Case("robot_symlink_loop", tb, ("track", "rec", "--robot", "loop", "--out", "t"), 2,
             r"loop: cannot read robot description"),
        Case("out_symlink_loop", tb, (*TRACK, "--out", "loop", "--force"), 2, r"loop: cannot resolve the path"),
        Case("out_in_a_read_only_folder", tb, (*TRACK, "--out", f"{ro}/est"), 2, r"cannot write there",
             setup="readonly"),
        Case("out_in_proc", tb, (*TRACK, "--out", "/proc/est"), 2, r"/proc.*cannot write there"),
        Case("plots_names_a_file", tb, ("evaluate", "est_old", "--truth", "rec", "--plots", "r.yaml"), 2,
             r"r.yaml: --plots names a regular file, not a folder"),
        Case("rrd_in_a_missing_folder", tb, (*TRACK, "--out", "e", "--rrd", "nowhere/e.rrd"), 2,
             r"nowhere: cannot write --rrd there \(no such directory\)"),
        Case("duration_nan", tb, ("simulate", "--out", "t", "--duration", "nan"), 2, r"--duration: must be finite"),
        Case("start_nan", tb, (*TRACK, "--out", "t", "--start", "nan"), 2, r"--start: must be finite"),
        Case("seed_negative", tb, ("simulate", "--out", "t", "--seed", "-1"), 2,
             r"--seed: must be an integer from 0 to 4294967295"),
        Case("samples_negative", tb, ("analyze", "--samples", "-1"), 2, r"--samples: must be an integer from 0"),
        Case("evaluate_a_prior_only_bag", tb, ("evaluate", "prior_only", "--truth", "rec"), 0, r"tip position"),
        Case("broken_pipe", tb, ("track", "rec", *R, "--out", "t"), 141, r"^$", outputs=("t",), pipe_closed=True),
        Case("smooth_on_a_1e300_reading", tb, ("smooth", "big", *R, "--out", "s"), 0,
             r"1 readings beyond their geometric bound", outputs=("s",)),
        Case("bag_is_a_fifo", hang, ("track", "fifo", *R, "--out", "t"), 2, r"fifo: the input bag is a FIFO",
             setup="fifo"),
        Case("robot_is_a_fifo", hang, ("track", "rec", "--robot", "fifo", "--out", "t"), 2,
             r"fifo: the robot description is a FIFO", setup="fifo"),
        Case("scenario_is_a_fifo", hang, ("simulate", "--scenario", "fifo", "--out", "t"), 2,
             r"fifo: the scenario is a FIFO", setup="fifo"),
        Case("idle_timeout_nan", hang, ("track", "--udp", "127.0.0.1:0", *R, "--idle-timeout", "nan"), 2,
             r"--idle-timeout: must be finite"),
        Case("modes_200", hang, ("track", "rec", "--robot", "modes_200.yaml", "--out", "t"), 2,
             bound + r"\.modes: at most 16 terms per component"),
        Case("analyze_a_million_samples", hang, ("analyze", "--samples", "1000000"), 2,
             r"--samples: must be an integer from 0 to 2000"),
        Case("simulate_a_year", hang, ("simulate", "--out", "t", "--duration", "86400"), 2,
             r"would need about \d+\.\d GiB \(at most 1.5\)"),
        Case("dot_bag_is_ros1", back, (*TRACK, "--out", "e.bag"), 0, r"", outputs=("e.bag",)),
        Case("ros1_needs_dot_bag", back, (*TRACK, "--out", "e", "--storage", "ros1"), 2,
             r"e: a ROS 1 bag \(--out with --storage ros1\) must end in .bag"),
        Case("ros2_folder_named_dot_bag", back, (*TRACK, "--out", "e.bag", "--storage", "mcap"), 2,
             r"e.bag: a ROS 2 bag folder \(mcap\) must not end in .bag"),
        Case("max_packets_0", nonsense, (*UDP, "--max-packets", "0"), 2, r"--max-packets: must be an integer from 1"),
        Case("max_packets_negative", nonsense, (*UDP, "--max-packets", "-5"), 2, r"--max-packets: must be an integer"),
        Case("idle_timeout_0", nonsense, ("track", "--udp", "127.0.0.1:0", *R, "--idle-timeout", "0"), 2,
             r"--idle-timeout: must be > 0"),
        Case("idle_timeout_negative", nonsense, ("track", "--udp", "127.0.0.1:0", *R, "--idle-timeout", "-1"), 2,
             r"--idle-timeout: must be > 0"),
        Case("iterations_negative", nonsense, (*TRACK, "--out", "t", "--iterations", "-1"), 2,
             r"--iterations: must be an integer from 1 to 100"),
        Case("max_iterations_negative", nonsense, ("smooth", "rec", *R, "--out", "t", "--max-iterations", "-1"), 2,
             r"--max-iterations: must be an integer from 1"),
        Case("window_nan", nonsense, ("smooth", "rec", *R, "--out", "t", "--window", "nan"), 2,
             r"--window: must be finite"),
        Case("sigma_nan", nonsense, (*TRACK, "--out", "t", "--sigma", "nan"), 2, r"--sigma: must be finite"),
        Case("gate_0", nonsense, (*TRACK, "--out", "t", "--gate", "0"), 2, r"--gate: must be in \(0, 1\)"),
        Case("strings_topic_is_joints_topic", nonsense, ("summary", "--robot", "same_topics.yaml"), 2,
             r"topics: strings and joints must be different topics"),
        Case("prior_out_is_robot", force, ("prior", *R, "--out", "r.yaml", "--force"), 2,
             r"r.yaml: the output would replace the input description"),
        Case("prior_loads_binary", tb, ("prior", *R, "--out", "p.yaml", "--loads", "binary.yaml"), 2, r"binary.yaml"),
        Case("prior_samples_0", nonsense, ("prior", *R, "--out", "p.yaml", "--samples", "0"), 2,
             r"--samples: must be an integer from 10"),
        Case("prior_modes_nonsense", nonsense, ("prior", *R, "--out", "p.yaml", "--modes", "a,b"), 2,
             r"--modes: not integers"),
        Case("plots_exist_without_force", nonsense, ("evaluate", "est_old", "--truth", "rec", "--plots",
                                                      "plots_old"), 2,
             r"plots_old/est_old_tip_error.png: exists already \(use --force to replace it\)"),
        Case("plots_replaced_with_force", nonsense, ("evaluate", "est_old", "--truth", "rec", "--plots", "plots_old",
                                                      "--force"), 0, r"wrote plots_old/est_old_nees.png",
             outputs=("plots_old",)),
    ]


CASES = cases()


def _setup(case: Case, work: Path) -> None:
    if case.setup == "fifo":
        os.mkfifo(work / "fifo")
    elif case.setup == "device":  # a null device of our own (never the system's /dev/null), or a FIFO
        try:
            os.mknod(work / "dev", 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        except PermissionError:
            os.mkfifo(work / "dev")
    elif case.setup == "readonly" and os.geteuid() != 0:
        (work / "readonly").mkdir()
        os.chmod(work / "readonly", 0o555)


def _run(case: Case, ws, base: Path) -> dict:
    started = time.perf_counter()
    work = fresh_copy(ws, base / case.id)
    _setup(case, work)
    before = tree_digest(work)
    if case.pipe_closed:  # stdout is a pipe whose reader has gone (``| head`` that exited)
        p = subprocess.Popen([EXE, *case.args], cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             stdin=subprocess.DEVNULL, preexec_fn=limits())
        assert p.stdout is not None and p.stderr is not None
        p.stdout.close()
        err = p.stderr.read().decode()
        status = p.wait(timeout=TIME_LIMIT_S)
        out = ""
    else:
        try:
            r = run_cli(case.args, work, fsize=case.fsize)
            status, out, err = r.returncode, r.stdout, r.stderr
        except subprocess.TimeoutExpired as exc:
            status, out, err = -1, "", f"timed out after {exc.timeout} s\n"
    after = tree_digest(work, skip=case.outputs)
    kept = {k: v for k, v in before.items() if not any(k == o or k.startswith(o + "/") for o in case.outputs)}
    result = {"status": status, "out": out, "err": err, "unchanged": after == kept,
              "changed": sorted(set(after.items()) ^ set(kept.items()))[:6],
              "outputs": [o for o in case.outputs if (work / o).exists()], "leftovers": leftovers(work), "work": work,
              "seconds": time.perf_counter() - started}
    if case.setup == "readonly" and os.geteuid() != 0:
        os.chmod(work / "readonly", 0o755)
    return result


@pytest.fixture(scope="module")
def results(workspace, tmp_path_factory):
    ws = workspace
    base = tmp_path_factory.mktemp("cases")
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {c.id: pool.submit(_run, c, ws, base) for c in CASES}
        out = {k: f.result() for k, f in futures.items()}
    count = sum(tracebacks(r["err"]) for r in out.values())
    print(f"\nreliability table: {len(CASES)} cases in {len({c.row for c in CASES})} rows, "
          f"{sum(r['status'] == c.status for c, r in zip(CASES, out.values()))} with the expected status, "
          f"{count} tracebacks; slowest: "
          + ", ".join(f"{k} {v['seconds']:.1f} s" for k, v in sorted(out.items(), key=lambda kv: -kv[1]["seconds"])[:8]))
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_row_of_the_table(case, results):
    r = results[case.id]
    where = f"{case.row}: iscr-fusion {' '.join(case.args)}\nstdout: {r['out'][-800:]}\nstderr: {r['err'][-1500:]}"
    assert tracebacks(r["err"]) == 0, where
    assert r["status"] == case.status, where
    if case.status == 2:
        assert r["err"].count("\n") == 1 and r["err"].startswith("iscr-fusion "), where
        assert re.search(case.message, r["err"]), where
    else:
        assert re.search(case.message, r["out"] + r["err"]), where
    assert r["unchanged"], f"{where}\nchanged: {r['changed']}"
    assert r["leftovers"] == [], where
    assert r["outputs"] == list(case.outputs), where


def test_outputs_of_the_table_are_complete(results):
    """What the successful rows wrote reads back: estimate bags, the ROS 1 bag named .bag, plots."""
    import numpy as np

    from iscr_fusion.io.bags import read_estimates
    w = {c.id: results[c.id]["work"] for c in CASES}
    for case, name in (("static_on_a_1e300_reading", "s"), ("smooth_on_a_1e300_reading", "s"),
                       ("stamps_backwards", "t"), ("force_replaces_earlier_estimate_bag", "est_old"),
                       ("dot_bag_is_ros1", "e.bag"), ("negative_stamps", "t"), ("broken_pipe", "t")):
        est = read_estimates(w[case] / name)
        assert len(est.t_ns) > 50 and np.all(np.isfinite(est.tip)) and np.all(np.isfinite(est.tip_cov)), case
    assert (w["dot_bag_is_ros1"] / "e.bag").is_file()  # a ROS 1 file, which every reader opens
    from iscr_fusion.cli import main
    root = w["dot_bag_is_ros1"]
    assert main(["track", str(root / "rec_sq"), "--robot", str(root / "r.yaml"), "--out", str(root / "e_sq"),
                 "--storage", "sqlite3", "--quiet"]) == 0
    for bag in ("e.bag", "e_sq", "prior_only"):  # evaluate reads every estimate bag the tool writes
        assert main(["evaluate", str(root / bag), "--truth", str(root / "rec"), "--json"]) == 0, bag
    assert len(read_estimates(w["stamps_all_equal"] / "t").t_ns) == 1  # the duplicates were dropped, and said so
    for n in ("est_old_tip_error.png", "est_old_backbone_error.png", "est_old_nees.png"):
        assert (w["plots_replaced_with_force"] / "plots_old" / n).read_bytes().startswith(b"\x89PNG\r\n")
