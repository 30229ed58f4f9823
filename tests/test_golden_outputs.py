"""The commands' outputs on the shipped recordings equal those stored before the issue-20 refactor
(``tests/golden.py``): estimates and covariances to 1e-9, tuned values to 1e-6 (relative)."""
from __future__ import annotations

import numpy as np
import pytest

import golden

ESTIMATE_ATOL = 1e-9
TUNED_RTOL = 1e-6


@pytest.mark.parametrize("name", golden.case_names())
def test_outputs_equal_the_stored_ones(name, tmp_path):
    got = golden.run_case(name, tmp_path)
    want = golden.load(name)
    assert sorted(got) == sorted(want)
    if "tuned_keys" in want:
        assert got["tuned_keys"].tolist() == want["tuned_keys"].tolist()
        np.testing.assert_allclose(got["tuned_values"], want["tuned_values"], rtol=TUNED_RTOL, atol=1e-12)
        return
    np.testing.assert_array_equal(got["t_ns"], want["t_ns"])
    for key in ("tip", "tip_cov", "backbone", "state_mean", "state_cov"):
        assert got[key].shape == want[key].shape, key
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=ESTIMATE_ATOL, err_msg=key)


def test_a_changed_output_is_caught(tmp_path):
    """The comparison is not vacuous: a covariance moved by 1e-8 fails it."""
    want = golden.load("track-iscr")
    moved = want["state_cov"].copy()
    moved[5, 0, 0] += 1e-8
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(moved, want["state_cov"], rtol=0, atol=ESTIMATE_ATOL)
