"""A non-editable install into a fresh venv runs the default-robot commands from an unrelated folder.

The wheel is built from a copy of the source tree (so the build sees what a clone has, the
``iscr_fusion/data`` link to ``datasets/`` included) and installed into a new venv with
``--no-deps``; its dependencies come from this test run's environment through a ``.pth`` line
(a path entry only: the editable install of this environment is not active there).  Nothing
is downloaded.
"""
from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from helpers import ROOT

IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
                                ".mypy_cache", ".ruff_cache", "demo_output", "*.rrd")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("pkg")
    src = tmp / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=IGNORE)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    wheel = next((tmp / "dist").glob("iscr_fusion-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "iscr_fusion/data/robots/iscr.yaml" in names and "iscr_fusion/data/scenarios/tip_load.yaml" in names
    assert "iscr_fusion/py.typed" in names and not any(n.endswith(".mcap") for n in names)
    assert "iscr_fusion/data/iscr.rviz" in names and "iscr_fusion/ros/node.py" in names
    assert "iscr_fusion/data/iscr_ros1.rviz" in names  # the ROS 1 RViz configuration beside the ROS 2 one
    env_dir = tmp / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    (Path(purelib) / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return env_dir


def run(env_dir: Path, cwd: Path, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(env_dir / "bin" / "iscr-fusion"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env={**env, "MPLBACKEND": "Agg"})


@pytest.mark.slow
def test_installed_package_is_not_the_source_tree(installed, tmp_path):
    r = subprocess.run([str(installed / "bin" / "python"), "-c", "import iscr_fusion, sys; print(iscr_fusion.__file__)"],
                       cwd=tmp_path, capture_output=True, text=True, check=True)
    assert str(installed) in r.stdout and str(ROOT) not in r.stdout


@pytest.mark.slow
def test_simulate_with_the_default_robot_from_another_folder(installed, tmp_path):
    r = run(installed, tmp_path, "simulate", "--out", "Y", "--duration", "1", "--rate", "10", "--quiet")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "Y" / "metadata.yaml").exists()
    r = run(installed, tmp_path, "summary")
    assert r.returncode == 0 and "robot 'iscr'" in r.stdout


@pytest.mark.slow
def test_demo_from_another_folder(installed, tmp_path):
    r = run(installed, tmp_path, "demo", "--out", "X", "--duration", "2", "--rate", "10", "--quiet")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "X" / "summary.md").exists() and (tmp_path / "X" / "plots" / "comparison_tip_error.png").exists()
    assert (tmp_path / "X" / "table.md").read_text().startswith("Measured by `iscr-fusion demo` on ")
