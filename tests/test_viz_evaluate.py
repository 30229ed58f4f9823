"""rerun recordings, evaluate, and the demo."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from conftest import ROOT
from iscr_fusion.bag import BagWriter, Estimate, read_for_robot, write_estimates
from iscr_fusion.cli import main
from iscr_fusion.evaluate import evaluate_bags
from iscr_fusion.lie import so3_exp
from iscr_fusion.pipeline import run_tracker, to_estimates
from iscr_fusion.simulate import simulate, write_simulation
from iscr_fusion.viz import ellipsoid, log_run

RERUN = Path(sys.executable).parent / "rerun"


def rrd_entities(path):
    out = {}
    for ch in RrdReader(str(path)).stream():
        out.setdefault(ch.entity_path, []).append(ch)
    return out


def test_rrd_verifies_and_holds_the_entities(iscr, tmp_path):
    sim = simulate(iscr, duration=1.0, rate=20.0, seed=2, outlier_rate=0.03)
    write_simulation(sim, tmp_path / "b")
    rec = read_for_robot(tmp_path / "b", iscr)
    res = run_tracker(iscr, rec)
    ests = to_estimates(iscr, res)
    # a known covariance at the tip: the ellipsoid's half-sizes are sigma * sqrt(eigenvalues)
    R = so3_exp([0.3, -0.2, 0.5])
    known = R @ np.diag([4e-6, 1e-6, 0.25e-6]) @ R.T
    ests[-1].tip_cov[:3, :3] = known
    log_run(iscr, rec, res, ests, rrd=tmp_path / "r.rrd", sigma=3.0)
    v = subprocess.run([str(RERUN), "rrd", "verify", str(tmp_path / "r.rrd")], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    ents = rrd_entities(tmp_path / "r.rrd")
    for e in ["/world/backbone", "/world/ellipsoids", "/world/tip/ellipsoid", "/world/strings", "/world/joints",
              "/world/base", "/world/truth/backbone", "/plots/state/j1/mean", "/plots/state/seg1/cx0/upper",
              "/plots/state/seg2/cz0/lower", "/plots/strings/seg1/s1/measured", "/plots/strings/seg1/s1/predicted",
              "/plots/nis/nis", "/plots/nis/bound"]:
        assert e in ents, e
    assert any(k.startswith("/plots/rejected/") for k in ents)
    # the last tip ellipsoid logged has the known covariance
    sizes = []
    for ch in ents["/world/tip/ellipsoid"]:
        rb = ch.to_record_batch()
        col = [c for c in rb.schema.names if c.endswith("half_sizes")][0]
        sizes += [np.array(v[0]) for v in rb.column(col).to_pylist() if v]
    w = np.sort(np.sqrt(np.linalg.eigvalsh(known)) * 3.0)
    assert np.allclose(np.sort(sizes[-1]), w, rtol=1e-5)
    h, q = ellipsoid(known, 3.0)
    assert np.allclose(np.sort(h), w)


def shifted(track_src, dst, shift):
    ests = []
    for e in track_src:
        T = e.tip.copy(); T[:3, 3] += shift
        B = e.backbone.copy(); B[:, :3, 3] += shift
        ests.append(Estimate(e.t_ns, e.mean, e.cov, T, e.tip_cov, B))
    write_estimates(dst, ests, "base")


def test_evaluate_truth_is_zero_and_shift_is_the_shift(iscr, tmp_path):
    sim = simulate(iscr, duration=1.0, rate=20.0, seed=4)
    write_simulation(sim, tmp_path / "truth")
    cov = np.eye(6) * 1e-6
    truth_est = [Estimate(t, np.zeros(3), np.eye(3), T, cov, B) for (t, _), T, B in
                 zip(sim.strings, sim.truth_tip, sim.truth_backbone)]
    write_estimates(tmp_path / "same", truth_est, "base")
    ev = evaluate_bags(tmp_path / "same", tmp_path / "truth")
    assert ev.tip_position.max < 1e-9 and ev.tip_orientation.max < 1e-6
    assert max(ev.backbone_rms_mm) < 1e-6 and ev.nees_position < 1e-9
    shift = np.array([0.003, -0.004, 0.0])  # 5 mm
    shifted(truth_est, tmp_path / "shift", shift)
    ev = evaluate_bags(tmp_path / "shift", tmp_path / "truth")
    assert np.isclose(ev.tip_position.mean, 5.0) and np.isclose(ev.tip_position.max, 5.0)
    assert np.allclose(ev.backbone_rms_mm, 5.0)
    assert ev.tip_orientation.max < 1e-6
    assert np.isclose(ev.nees_position, (shift @ shift) / 1e-6)
    assert ev.coverage_tip_2sigma == 0.0


def test_evaluate_cli_json_and_plots(iscr, tmp_path, capsys):
    sim = simulate(iscr, duration=1.0, rate=20.0, seed=5)
    write_simulation(sim, tmp_path / "b")
    assert main(["track", str(tmp_path / "b"), "--robot", str(ROOT / "datasets/robots/iscr.yaml"),
                 "--out", str(tmp_path / "e"), "--quiet"]) == 0
    assert main(["evaluate", str(tmp_path / "e"), "--truth", str(tmp_path / "b"), "--json",
                 "--plots", str(tmp_path / "p"), "--robot", str(ROOT / "datasets/robots/iscr.yaml")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["estimates"] == 21 and d["tip_position"]["unit"] == "mm" and 0 <= d["coverage_backbone_2sigma"] <= 1
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["e_backbone_error.png", "e_nees.png", "e_tip_error.png"]
    assert main(["evaluate", str(tmp_path / "e")]) == 2  # no truth
    assert "no truth" in capsys.readouterr().err


def test_demo_end_to_end_under_five_minutes(tmp_path):
    t0 = time.perf_counter()
    r = subprocess.run([str(Path(sys.executable).parent / "iscr-fusion"), "demo", "--out", str(tmp_path / "demo"), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    elapsed = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    assert elapsed < 300
    d = tmp_path / "demo"
    for f in ["summary.md", "ekf.rrd", "smoother.rrd", "recording/metadata.yaml", "ekf/metadata.yaml",
              "smoother/metadata.yaml", "static/metadata.yaml", "plots/comparison_tip_error.png"]:
        assert (d / f).exists(), f
    rows = [ln for ln in (d / "summary.md").read_text().splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert len(rows) == 3
    rms = [float(r.split("|")[3]) for r in rows]
    assert rms == sorted(rms)  # ranked by measured error
    methods = [r.split("|")[2].strip() for r in rows]
    assert {m.split()[0] for m in methods} == {"factor-graph", "EKF", "static"}
    assert methods[-1].startswith("static")  # the seed's baseline is the one to beat
    assert not (tmp_path / ".demo.partial").exists()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    r = subprocess.run([str(Path(sys.executable).parent / "iscr-fusion"), "demo", "--out", str(other), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not an earlier demo output" in r.stderr
    assert (other / "precious.txt").read_text() == "keep"


def test_evaluate_needs_only_the_truth_topics(iscr, tmp_path):
    sim = simulate(iscr, duration=0.5, rate=10.0, seed=6)
    with BagWriter(tmp_path / "truth_only") as w:  # no sensor topics at all
        for (t, _), T in zip(sim.strings, sim.truth_tip):
            w.write("/iscr/truth/tip", w.pose_stamped(t, "base", T), t)
    ests = [Estimate(t, np.zeros(1), np.eye(1), T, np.eye(6) * 1e-6, np.stack([T])) for (t, _), T in
            zip(sim.strings, sim.truth_tip)]
    write_estimates(tmp_path / "e", ests, "base")
    ev = evaluate_bags(tmp_path / "e", tmp_path / "truth_only")
    assert ev.estimates == 6 and ev.tip_position.max < 1e-9 and ev.backbone_rms_mm == []
