"""The README's command block runs as written in an empty folder, from start to end: the
recordings, the estimators with the truth copied in, tune, evaluate, export, the URDF, several
recordings at once and a live UDP session with its sender, which ends by itself."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import ROOT

MARK = "<!-- readme-block: runs as written in an empty folder (tests/test_readme_block.py) -->"


def readme_block() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(re.escape(MARK) + r"\n```sh\n(.*?)```", text, flags=re.S)
    assert m, "the README marks its runnable command block"
    return m.group(1)


def test_the_block_is_self_contained():
    block = readme_block()
    assert "datasets/" not in block and "my_robot" not in block and "lab/" not in block  # nothing from the clone
    assert "--udp" in block and "send_packets" in block and "--idle-timeout" in block  # sender and end shown
    assert "--with-truth" in block and "export" in block


@pytest.mark.slow
def test_readme_block_runs_as_written_in_an_empty_folder(tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg", "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", readme_block()], cwd=tmp_path, capture_output=True,
                       text=True, timeout=1500, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = r.stdout
    for made in ("rec", "rec2", "ekf", "ekf.rrd", "smoothed", "tuned.yaml", "ekf_tuned", "plots", "smoothed.tum",
                 "robot.urdf", "batch/rec", "batch/rec2", "live"):
        assert (tmp_path / made).exists(), made
    assert "3 of 3 inputs done" in out and "2 of 2 inputs done" in out
    sent = int(re.search(r"sent (\d+) packets", out).group(1))
    live = re.search(r"ekf \(live udp\): (\d+) estimates from (\d+) messages", out)
    assert live and int(live.group(2)) == sent and int(live.group(1)) > 0  # loopback: every packet arrived
    assert "wrote live" in out
    assert len((tmp_path / "smoothed.tum").read_text().splitlines()) > 0
