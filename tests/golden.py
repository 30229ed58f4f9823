"""Golden outputs: what `track`, `smooth`, `static` and `tune` wrote on the shipped recordings
before the issue-20 refactor, so that every later change is checked against them.

``python tests/golden.py`` (from the repository root) regenerates ``tests/data/golden/``; do that
only for a change that is *meant* to move the numbers, and say so in its commit message.  The test
(``tests/test_golden_outputs.py``) runs every case through the real command line (``main``) and
compares the estimate bag read back (tip poses and covariances, backbone frames, state means and
covariances) to 1e-9, and tuned descriptions to 1e-6 (relative).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden"
BAGS = {"iscr": ROOT / "datasets" / "bags" / "iscr_tip_load",
        "single": ROOT / "datasets" / "bags" / "single_segment_pushes"}
ROBOTS = {"iscr": ROOT / "datasets" / "robots" / "iscr.yaml",
          "single": ROOT / "datasets" / "robots" / "single_segment.yaml"}

ESTIMATOR_CASES: dict[str, list[str]] = {
    "track": ["track"],
    "track_cv": ["track", "--motion", "constant_velocity"],
    "track_iekf": ["track", "--iterations", "3"],
    "track_adaptive": ["track", "--adaptive"],
    "track_unscented": ["track", "--propagation", "unscented"],
    "track_tune": ["track", "--tune"],
    "smooth": ["smooth"],
    "smooth_window": ["smooth", "--window", "2"],
    "smooth_cauchy": ["smooth", "--robust", "cauchy"],
    "smooth_tune": ["smooth", "--tune"],
    "static": ["static"],
}
"""Case name -> command and flags; each runs on both shipped recordings (``BAGS``)."""
EXTRA_FLAGS = {"single": ["--tendon-bias"]}
"""The single-segment recording was simulated with a tendon bias (``datasets/README.md``)."""
TUNE_CASES = {"tune": ["tune"]}
BACKBONE_EVERY = 10
"""Backbone frames are kept for every 10th estimate (their top 3x4 rows) to keep the files small."""


def case_names() -> list[str]:
    return [f"{c}-{r}" for c in [*ESTIMATOR_CASES, *TUNE_CASES] for r in BAGS]


def _numbers(node: object, path: str = "") -> dict[str, float]:
    """Every numeric leaf of a YAML tree, keyed by its path (lists indexed, chain entries by name)."""
    out: dict[str, float] = {}
    if isinstance(node, dict):
        for k, v in node.items():
            out |= _numbers(v, f"{path}/{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            key = v.get("name", i) if isinstance(v, dict) else i
            out |= _numbers(v, f"{path}[{key}]")
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        out[path] = float(node)
    return out


def run_case(name: str, tmp: Path) -> dict[str, np.ndarray]:
    """Run one case (``<case>-<bag>``) through the command line; its outputs as arrays."""
    from iscr_fusion.cli import main
    from iscr_fusion.io.bags import read_estimates

    case, bag = name.rsplit("-", 1)
    flags = [*EXTRA_FLAGS.get(bag, [])]
    if case in TUNE_CASES:
        out = tmp / f"{name}.yaml"
        argv = [*TUNE_CASES[case], str(BAGS[bag]), "--robot", str(ROBOTS[bag]), "--out", str(out), "--quiet", *flags]
        if main(argv) != 0:
            raise RuntimeError(f"{argv} failed")
        nums = _numbers(yaml.safe_load(out.read_text()))
        keys = sorted(nums)
        return {"tuned_keys": np.array(keys), "tuned_values": np.array([nums[k] for k in keys])}
    out = tmp / name
    argv = [*ESTIMATOR_CASES[case], str(BAGS[bag]), "--robot", str(ROBOTS[bag]), "--out", str(out), "--quiet", *flags]
    if main(argv) != 0:
        raise RuntimeError(f"{argv} failed")
    est = read_estimates(out)
    return {"t_ns": np.asarray(est.t_ns), "tip": np.asarray(est.tip), "tip_cov": np.asarray(est.tip_cov),
            "backbone": np.stack(est.backbone)[::BACKBONE_EVERY, :, :3, :], "state_mean": np.stack(est.mean),
            "state_cov": np.stack(est.cov)}


def load(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN / f"{name}.npz") as z:
        return {k: z[k] for k in z.files}


def main(argv: list[str]) -> int:
    import tempfile
    GOLDEN.mkdir(parents=True, exist_ok=True)
    names = argv or case_names()
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            arrays = run_case(name, Path(d))
            np.savez_compressed(GOLDEN / f"{name}.npz", **arrays)
            print(name, {k: v.shape for k, v in arrays.items()})
    (GOLDEN / "README.md").write_text(
        "Outputs of the commands on the shipped recordings, stored before the issue-20 refactor.\n"
        "Regenerate with `python tests/golden.py` only for a change meant to move the numbers.\n"
        f"Cases: {json.dumps(case_names())}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
