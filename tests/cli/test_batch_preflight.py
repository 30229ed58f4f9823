"""Several inputs (``--out-dir``): what the runs share is checked once, so a bad robot description or
an ``--out-dir`` inside an input is one error line for the command, not a failed row per input."""

from __future__ import annotations

import pytest

from helpers import ROBOTS
from iscr_fusion.cli import main


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    assert main(["simulate", "--out", str(root / "rec"), "--duration", "1", "--rate", "10", "--quiet"]) == 0
    return root / "rec"


@pytest.mark.parametrize("case", ["robot is a folder", "out-dir is the input", "out-dir inside the input"])
def test_shared_inputs_are_checked_once(rec, case, tmp_path, capsys):
    robot = str(ROBOTS / "iscr.yaml")
    out_dir = str(tmp_path / "o")
    if case == "robot is a folder":
        robot = str(tmp_path)
    elif case == "out-dir is the input":
        out_dir = str(rec)
    else:
        out_dir = str(rec / "sub")
    before = sorted(p.name for p in rec.iterdir())
    for cmd in ("static", "track", "smooth"):
        assert main([cmd, str(rec), "--robot", robot, "--out-dir", out_dir, "--quiet"]) == 2
        out, err = capsys.readouterr()
        assert err.count("\n") == 1 and "error:" in err and "failed" not in err, err
    assert sorted(p.name for p in rec.iterdir()) == before
    assert not (tmp_path / "o").exists()
