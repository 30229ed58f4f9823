"""The public names that users' scripts call: the README example as written, every name of
``iscr_fusion.__all__``, and every command-line flag of the first version."""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import iscr_fusion as isf
from helpers import ROBOTS, ROOT
from iscr_fusion.cli import build_parser

FIRST_VERSION_ALL = [
    "BagError", "EncoderModel", "IscrFusionError", "Revolute", "Robot", "RobotDescriptionError",
    "Segment", "SensorSuite", "ShapeSolution", "StateLayout", "StringModel", "TendonModel", "TrackEstimate",
    "Tracker", "solve_shape", "solve_shape_linear",
]
ESTIMATOR_FLAGS = ["--robot", "--out", "--storage", "--force", "--start", "--end", "--motion", "--tendon-bias",
                   "--points-per-segment", "--rrd", "--spawn", "--connect", "--sigma", "--quiet", "--strings-msg",
                   "--strings-type", "--values-field", "--names-field"]
FIRST_VERSION_FLAGS = {
    "summary": ["--robot"],
    "analyze": ["--robot", "--samples", "--bend-deg", "--seed"],
    "simulate": ["--robot", "--out", "--duration", "--rate", "--joint-rate", "--seed", "--truth", "--truth-motion",
                 "--scenario", "--outlier-rate", "--dropout-rate", "--tendon-bias", "--frames-per-segment",
                 "--storage", "--force", "--quiet"],
    "track": ESTIMATOR_FLAGS + ["--gate", "--no-gating", "--iterations", "--udp", "--max-packets", "--idle-timeout"],
    "smooth": ESTIMATOR_FLAGS + ["--robust", "--window", "--max-iterations"],
    "static": ESTIMATOR_FLAGS,
    "evaluate": ["--truth", "--robot", "--json", "--plots", "--name"],
    "demo": ["--out", "--robot", "--duration", "--rate", "--seed", "--quiet"],
}


def readme_python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_example_runs_as_written(tmp_path):
    blocks = readme_python_blocks()
    assert blocks, "the README has a python example"
    script = tmp_path / "example.py"
    script.write_text("\n".join(blocks))
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr


def test_every_public_name_resolves():
    assert set(FIRST_VERSION_ALL) <= set(isf.__all__)
    for name in isf.__all__:
        assert getattr(isf, name) is not None, name
    assert isf.__version__ == __import__("iscr_fusion._version", fromlist=["x"]).__version__
    with pytest.raises(AttributeError):
        isf.NoSuchThing  # noqa: B018


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", sorted(FIRST_VERSION_FLAGS))
def test_every_first_version_flag_is_accepted(command):
    sub = subcommands()
    assert command in sub
    options = {o for a in sub[command]._actions for o in a.option_strings}
    missing = [f for f in FIRST_VERSION_FLAGS[command] if f not in options]
    assert missing == []


def test_the_api_in_the_readme_example_in_detail():
    robot = isf.Robot.from_yaml(ROBOTS / "iscr.yaml")
    x = robot.zero_state()
    x[robot.slices["seg1"]] = [4.0, 0.0, 0.0, 0.0, 0.0]
    T, J = robot.tip_and_jacobian(x)
    assert T.shape == (4, 4) and J.shape == (6, robot.state_size)
    assert np.allclose(robot.tip_jacobian(x), J) and np.allclose(robot.tip(x), T)
    assert robot.backbone(x, points_per_segment=21).shape == (42, 4, 4)
    seg = robot.segment("seg1")
    c = x[robot.slices["seg1"]]
    assert seg.string_readings(c).shape == (4,) and seg.string_lengths(c).shape == (4,)
    assert seg.string_jacobian(c).shape == (4, 5) and seg.tendon_jacobian(c).shape == (4, 5)
    assert seg.tendon_readings(c).shape == (4,) and seg.tendon_lengths(c).shape == (4,)
    assert seg.frames(c, [0.0, 0.1, 0.25]).shape == (3, 4, 4)
    readings = isf.SensorSuite(isf.StateLayout(robot)).predict(x)
    sol = isf.solve_shape(robot, readings)
    assert sol.converged and abs(sol.mean[robot.slices["seg1"].start] - 4.0) < 1e-2
    tracker = isf.Tracker(robot, isf.TrackerParams(motion="constant_velocity"))
    est = tracker.update(0, strings={"seg1/s1": 0.0012}, joints={"j1": 0.1})
    assert est.t_ns == 0 and est.tip_cov.shape == (6, 6) and est.nis is not None and est.rejected == []
    frames, covs = est.backbone(5)
    assert frames.shape == (10, 4, 4) and covs.shape == (10, 3, 3)
    assert robot.state_names[0] == "j1" and robot.state_size == 13
    assert isf.Robot.from_dict(robot.description).state_size == 13
    assert robot.string_names == ["seg1/s1", "seg1/s2", "seg1/s3", "seg1/s4",
                                  "seg2/s1", "seg2/s2", "seg2/s3", "seg2/s4"]


def test_segment_defaults_equal_the_description_defaults():
    """A Segment built in code and one from a YAML without prior/process sigmas agree."""
    from iscr_fusion.kinematics.segment import Segment
    seg = Segment("s", 0.2, (2, 2, 1))
    yaml_seg = isf.Robot.from_dict({"chain": [{"type": "continuum", "name": "s", "length": 0.2,
                                                "modes": [2, 2, 1]}]}).segment("s")
    assert np.array_equal(seg.prior_sigma, yaml_seg.prior_sigma)
    assert np.array_equal(seg.process_sigma, yaml_seg.process_sigma)
    j = isf.Revolute("j", [0, 0, 1])
    yaml_j = isf.Robot.from_dict({"chain": [{"type": "revolute", "name": "j", "axis": [0, 0, 1],
                                              "encoder_sigma": 1e-3}]}).joints[0]
    assert (j.prior_sigma, j.process_sigma) == (yaml_j.prior_sigma, yaml_j.process_sigma)


def test_the_parser_imports_no_numerical_library():
    """``iscr-fusion --help`` (and every refused command line) starts fast: building the parser
    imports none of the heavy libraries; the commands import them when they run."""
    import subprocess
    import sys
    heavy = ("numpy", "scipy", "gtsam", "numba", "rosbags", "filterpy", "matplotlib", "rerun", "ruamel")
    code = ("import sys\nfrom iscr_fusion.cli.parser import build_parser\nbuild_parser()\n"
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"imported at --help: {out}"
