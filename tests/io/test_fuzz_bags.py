"""Fuzzed bag files (hypothesis): a recording in each of the three storages (mcap, sqlite3, ROS 1),
its data file or its ``metadata.yaml`` truncated, flipped or overwritten at random offsets, run
through ``iscr-fusion track`` (in this process, for speed; the same ``main`` as the console
script).  Each gives estimates (status 0) or the one exit-2 line; never a traceback, a hang or an
allocation past the bounds of ``fuzzing.bounded``, and never a partial output."""
from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FAST, Tally, drive
from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.io.reader import read_estimates
from reliability import leftovers

STORAGES = {"mcap": "rec", "sqlite3": "rec_sq", "ros1": "rec.bag"}


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    for storage, name in STORAGES.items():
        assert main(["simulate", "--robot", ROBOT, "--out", str(d / name), "--duration", "2", "--rate", "10",
                     "--storage", storage, "--quiet"]) == 0
    return d


@st.composite
def damage(draw):
    storage = draw(st.sampled_from(sorted(STORAGES)))
    target = draw(st.sampled_from(["data", "data", "data", "metadata"])) if storage != "ros1" else "data"
    how = draw(st.sampled_from(["truncate", "flip", "flip", "overwrite"]))
    at = draw(st.floats(0.0, 1.0))
    flips = draw(st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), min_size=1, max_size=8))
    junk = draw(st.binary(min_size=1, max_size=64))
    return storage, target, how, at, flips, junk


def apply(src: Path, dst: Path, case) -> Path:
    storage, target, how, at, flips, junk = case
    bag = dst / STORAGES[storage]
    (shutil.copytree if src.is_dir() else shutil.copy)(src, bag)
    if storage == "ros1":
        f = bag
    elif target == "metadata":
        f = bag / "metadata.yaml"
    else:
        f = next(p for p in bag.iterdir() if p.name != "metadata.yaml")
    data = bytearray(f.read_bytes())
    k = int(at * (len(data) - 1))
    if how == "truncate":
        data = data[:k]
    elif how == "flip":
        for pos, mask in flips:
            data[int(pos * (len(data) - 1))] ^= mask
    else:
        data[k:k + len(junk)] = junk
    f.write_bytes(bytes(data))
    return bag


def exercise(sources: Path, work: Path, case) -> int:
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    bag = apply(sources / STORAGES[case[0]], work, case)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(["track", str(bag), "--robot", ROBOT, "--out", str(work / "est"), "--quiet"])
    assert status in (0, 2), (status, err.getvalue())
    assert leftovers(work) == []
    if status == 2:
        assert err.getvalue().count("\n") == 1 and not (work / "est").exists(), err.getvalue()
    else:
        est = read_estimates(work / "est")
        assert len(est.t_ns) > 0 and np.all(np.isfinite(est.tip)) and np.all(np.isfinite(est.tip_cov))
    return status


def fuzz(cfg, name, sources, work):
    tally = Tally(name)

    @cfg
    @given(damage())
    def check(case):
        if tally.run(lambda: exercise(sources, work, case)) == 2:
            tally.errors += 1  # main printed the one line

    return drive(tally, check)


def test_damaged_bags_give_estimates_or_one_error(sources, tmp_path):
    fuzz(FAST, "damaged bags (mcap, sqlite3, ros1)", sources, tmp_path / "w")

