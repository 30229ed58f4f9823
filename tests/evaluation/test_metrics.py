"""evaluate: zero error against itself, a known shift is measured as that shift, JSON and plots."""
from __future__ import annotations

import json

import numpy as np

from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.cli.commands.evaluate import evaluate_bags
from iscr_fusion.estimation.types import Estimate
from iscr_fusion.io.bags import BagWriter, write_estimates, write_simulation
from iscr_fusion.simulation.simulate import simulate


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
    assert main(["track", str(tmp_path / "b"), "--robot", ROBOT,
                 "--out", str(tmp_path / "e"), "--quiet"]) == 0
    assert main(["evaluate", str(tmp_path / "e"), "--truth", str(tmp_path / "b"), "--json",
                 "--plots", str(tmp_path / "p"), "--robot", ROBOT]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["estimates"] == 21 and d["tip_position"]["unit"] == "mm" and 0 <= d["coverage_backbone_2sigma"] <= 1
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["e_backbone_error.png", "e_nees.png", "e_tip_error.png"]
    assert main(["evaluate", str(tmp_path / "e")]) == 2  # no truth
    assert "no truth" in capsys.readouterr().err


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
