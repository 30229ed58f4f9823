"""The demo end to end: every output, methods ranked by measured error, a foreign folder is never replaced."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    r = subprocess.run([str(Path(sys.executable).parent / "iscr-fusion"), "demo", "--out", str(tmp_path / "demo"), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = tmp_path / "demo"
    for f in ["summary.md", "ekf.rrd", "smoother.rrd", "recording/metadata.yaml", "ekf/metadata.yaml",
              "smoother/metadata.yaml", "static/metadata.yaml", "plots/comparison_tip_error.png", "table.md",
              "design_table.md"]:
        assert (d / f).exists(), f
    rows = [ln for ln in (d / "summary.md").read_text().splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert len(rows) == 5  # three methods with hand-set noise, the EKF and the smoother tuned
    rms = [float(r.split("|")[3]) for r in rows]
    assert rms == sorted(rms)  # ranked by measured error
    methods = [r.split("|")[2].strip() for r in rows]
    assert {m.split()[0].rstrip(",") for m in methods} == {"factor-graph", "EKF", "static"}
    assert methods[-1].startswith("static")  # the seed's baseline is the one to beat
    text = (d / "summary.md").read_text()
    side = [ln for ln in text.splitlines() if ln.startswith("| factor-graph smoother (gtsam) |")]
    assert side and float(side[0].split("|")[3]) < float(side[0].split("|")[2])  # tuned beats hand-set
    # table.md is the summary's ranked table, as the README includes it (benchmarks/readme.py)
    assert [ln for ln in (d / "table.md").read_text().splitlines() if ln.startswith("| ") and ln[2].isdigit()] == rows
    assert not (tmp_path / ".demo.partial").exists()
    # a second demo replaces the first: every entry it writes is one the pre-flight recognises
    from iscr_fusion.cli.preflight import DEMO_ENTRIES, earlier_demo_folder
    assert {e.name for e in d.iterdir()} <= DEMO_ENTRIES and earlier_demo_folder(d)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    r = subprocess.run([str(Path(sys.executable).parent / "iscr-fusion"), "demo", "--out", str(other), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not an earlier demo output" in r.stderr
    assert (other / "precious.txt").read_text() == "keep"
