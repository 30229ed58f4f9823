"""The flags of the long or live commands (kept out of the in-process flag fuzzer) are bounded too:
a hostile number is one error line and exit status 2, before any work."""

from __future__ import annotations

import pytest

from iscr_fusion.cli import main


@pytest.mark.parametrize("argv", [
    ["design", "--out", "x.yaml", "--starts", "99999999999999999999"],
    ["design", "--out", "x.yaml", "--shapes", "1000000"],
    ["design", "--out", "x.yaml", "--knots", "0"],
    ["design", "--out", "x.yaml", "--strings", "100000"],
    ["design", "--out", "x.yaml", "--bend-deg", "inf"],
    ["urdf", "--out", "x.urdf", "--disks", "1000000"],
    ["prior", "--robot", "r.yaml", "--out", "x.yaml", "--samples", "99999999999999999999"],
    ["prior", "--robot", "r.yaml", "--out", "x.yaml", "--jobs", "0"],
    ["prior", "--robot", "r.yaml", "--out", "x.yaml", "--seed", "-1"],
    ["tune", "rec", "--robot", "r.yaml", "--out", "t.yaml", "--end", "1e308"],
    ["ros-play", "rec", "--rate", "-1"],
    ["ros-play", "rec", "--wait", "nan"],
    ["ros-play", "rec", "--qos-depth", "-5"],
])
def test_hostile_numbers_are_one_line_exit_2(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: argument" in err, err
    assert list(tmp_path.iterdir()) == []
