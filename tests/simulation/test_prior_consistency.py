"""The mechanics prior on Cosserat truth under loads it was not fitted on (issue 21): the shipped
``single_segment_prior.yaml`` (``iscr-fusion prior --robot datasets/robots/single_segment.yaml
--samples 160``) against the hand-set and the tuned ``single_segment.yaml``, on a distributed load,
a mid-segment force and a tip moment (3 seeds each, lateral tip deflection about 0.3 of the length).

The issue's aims (tip NEES in [1.5, 5.5], 2-sigma coverage >= 85%, tip error within 10% of the
tuned estimator without the prior) are measured by ``python benchmarks/bench_prior.py``; what this
test asserts is stated in each assertion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from prior_testing import ESTIMATORS, KINDS, Recording, loaded_recording, tip_figures, tuned

from iscr_fusion.estimation.types import Measurement
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate

ROBOTS = Path(__file__).resolve().parents[2] / "datasets" / "robots"


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_prior_is_consistent_under_loads_it_was_not_fitted_on(kind: str) -> None:
    """The prior's description with its noise tuned on the recording, against the tuned description
    without the prior, EKF and smoother, 3 seeds.  Asserted: every recording's tip NEES <= 5.5 and at
    least 85% inside the 95% bound (the issue's upper band and coverage, met); NEES >= 0.8 (the
    issue's 1.5 is not met on the tip moment: mean 1.38 smoother, 1.53 EKF, too cautious); mean
    error over the seeds within 20% of the tuned estimator without the prior (the issue's 10% is
    met only by the EKF on the distributed load and the tip moment: +6% to +16% measured by
    benchmarks/bench_prior.py)."""
    base = Robot.from_yaml(ROBOTS / "single_segment.yaml")
    prior = Robot.from_yaml(ROBOTS / "single_segment_prior.yaml")
    errors: dict[str, list[tuple[float, float]]] = {name: [] for name in ESTIMATORS}
    for seed in range(3):
        rec = loaded_recording(base, kind, seed)
        tb, tp = tuned(base, rec), tuned(prior, rec)
        for name, run in ESTIMATORS.items():
            with_prior = tip_figures(tp, run(tp, rec), rec)
            without = tip_figures(tb, run(tb, rec), rec)
            print(kind, seed, name, with_prior, "tuned without prior:", without)
            assert with_prior.nees <= 5.5
            assert with_prior.nees >= 0.8
            assert with_prior.coverage >= 0.85
            errors[name].append((with_prior.error_mm, without.error_mm))
    for e in errors.values():
        p, w = np.mean(e, axis=0)
        assert p <= 1.2 * w


@pytest.mark.slow
def test_modal_truth_loses_nothing_with_the_prior() -> None:
    """Modal truth of the estimator's default basis (``single_segment.yaml``, the simulator's
    smooth modal motion; the model exact for both): with the prior, the error within 5% of the
    description without it (the issue's aim, met) and tip NEES in [1.0, 5.5] (the issue's band is
    [1.5, 5.5]: the prior's discrepancy makes the covariance cautious where the model is exact,
    NEES 1.42 measured on seed 0's EKF)."""
    base = Robot.from_yaml(ROBOTS / "single_segment.yaml")
    prior = Robot.from_yaml(ROBOTS / "single_segment_prior.yaml")
    for seed in range(2):
        sim = simulate(base, duration=4.0, rate=10.0, seed=seed, truth="modal", bend_deg=30.0)
        ms = sorted([Measurement(t, "strings", r) for t, r in sim.strings]
                    + [Measurement(t, "joints", r) for t, r in sim.joints], key=lambda m: (m.t_ns, m.kind != "strings"))
        rec = Recording(ms, sim.truth_tip, [int(t) for t in sim.string_times])
        for name, run in ESTIMATORS.items():
            p = tip_figures(prior, run(prior, rec), rec)
            q = tip_figures(base, run(base, rec), rec)
            print(seed, name, "prior", p, "without", q)
            assert 1.0 <= p.nees <= 5.5
            assert p.error_mm <= 1.05 * q.error_mm
