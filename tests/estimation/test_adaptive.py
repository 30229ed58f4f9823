"""The adaptive tracker keeps its NIS in band when the motion speeds up tenfold; the fixed one does not."""
from __future__ import annotations

import numpy as np

from helpers import SCENARIOS
from iscr_fusion.estimation.tracker import Tracker, TrackerParams
from iscr_fusion.estimation.tune import tune
from iscr_fusion.estimation.types import Measurement, sorted_by_time
from iscr_fusion.evaluation.consistency import chi2_band
from iscr_fusion.simulation.scenario import Scenario
from iscr_fusion.simulation.simulate import simulate

SPEEDUP_S = 10.0
SETTLE_S = 1.0


def windows(robot, ms, adaptive):
    """Per second of the recording: (sum of NIS, dof)."""
    tr = Tracker(robot, TrackerParams(adaptive=adaptive))
    t0 = ms[0].t_ns
    out: dict[int, list[float]] = {}
    for m in ms:
        e = tr.fuse(m)
        if e.nis is not None:
            w = out.setdefault(int((m.t_ns - t0) // 1_000_000_000), [0.0, 0])
            w[0] += e.nis
            w[1] += e.nis_dof
    return tr, [out[k] for k in sorted(out)]


def test_adaptive_noise_follows_a_tenfold_speed_up(iscr):
    sc = Scenario.from_yaml(SCENARIOS / "speedup.yaml")
    assert sc.speedup == (SPEEDUP_S, 10.0) and np.allclose(sc.warp(np.array([5.0, 10.0, 11.0])), [5.0, 10.0, 20.0])
    sim = simulate(iscr, duration=20.0, rate=50.0, seed=1, scenario=sc)
    ms = sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                        + [Measurement(t, "joints", d) for t, d in sim.joints])
    t0 = ms[0].t_ns
    slow = [m for m in ms if m.t_ns - t0 < SPEEDUP_S * 1e9]
    robot = tune(iscr, slow, params=("process", "sensors")).tuned_robot  # the noise of the slow half
    after = slice(int(SPEEDUP_S + SETTLE_S), None)
    stats = {}
    for adaptive in (False, True):
        tr, w = windows(robot, ms, adaptive)
        fast = w[after]
        inside = [chi2_band(int(d))[0] <= a / d <= chi2_band(int(d))[1] for a, d in fast]
        mean = sum(a for a, _ in fast) / sum(d for _, d in fast)
        stats[adaptive] = (np.mean(inside), mean, tr)
        print(f"{'adaptive' if adaptive else 'fixed'}: NIS per dof after the speed-up {mean:.3f}, "
              f"{100 * np.mean(inside):.0f}% of 1-s windows inside their 95% band")
    fixed, adapt = stats[False], stats[True]
    slow_fixed = windows(robot, slow, False)[1]
    assert 0.9 < sum(a for a, _ in slow_fixed) / sum(d for _, d in slow_fixed) < 1.1  # tuned: consistent when slow
    assert fixed[0] == 0.0 and fixed[1] > 2.0  # the fixed noise leaves the band when the pace changes
    assert adapt[0] >= 0.7 and 0.9 < adapt[1] < 1.1
    assert max(adapt[2].adaptive.scale[s.name] for s in iscr.segments) > 10.0  # it raised the noise
    assert adapt[2].counts["rejected"] < 0.2 * fixed[2].counts["rejected"]
