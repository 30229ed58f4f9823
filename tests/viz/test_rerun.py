"""rerun recordings: the file verifies and holds every entity, ellipsoids have the covariance's axes."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from iscr_fusion.estimation.propagate import to_estimates
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.kinematics.lie import so3_exp
from iscr_fusion.simulation.simulate import simulate
from iscr_fusion.viz.rerun_log import ellipsoid, log_run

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
    res = run_tracker(iscr, rec.measurements)
    ests = to_estimates(iscr, res)
    # a known covariance at the tip: the ellipsoid's half-sizes are sigma * sqrt(eigenvalues)
    R = so3_exp([0.3, -0.2, 0.5])
    known = R @ np.diag([4e-6, 1e-6, 0.25e-6]) @ R.T
    ests[-1].tip_cov[:3, :3] = known
    log_run(iscr, res, ests, rec.truth_backbone, rrd=tmp_path / "r.rrd", sigma=3.0)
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
        col = next(c for c in rb.schema.names if c.endswith("half_sizes"))
        sizes += [np.array(v[0]) for v in rb.column(col).to_pylist() if v]
    w = np.sort(np.sqrt(np.linalg.eigvalsh(known)) * 3.0)
    assert np.allclose(np.sort(sizes[-1]), w, rtol=1e-5)
    h, q = ellipsoid(known, 3.0)
    assert np.allclose(np.sort(h), w)
