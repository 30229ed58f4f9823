"""Helpers shared by the tests: paths, central differences, tip error, the 'model matches' data."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "datasets" / "robots"
SCENARIOS = ROOT / "datasets" / "scenarios"
ROBOT = str(ROBOTS / "iscr.yaml")


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """Frobenius-norm relative error ||a - b|| / max(||b||, tiny)."""
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def central_difference(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Jacobian of ``f`` at ``x`` by central differences:
    ``out[..., i] = (f(x + eps e_i) - f(x - eps e_i)) / (2 eps)``."""
    x = np.asarray(x, dtype=float)
    cols = [(np.asarray(f(x + eps * e)) - np.asarray(f(x - eps * e))) / (2 * eps) for e in np.eye(len(x))]
    return np.stack(cols, axis=-1)


def tip_rms(robot, means, truth_tips) -> float:
    """RMS tip position error [m] of state means against truth tip poses (same length)."""
    n = robot.state_size
    err = [robot.tip(np.asarray(x)[:n])[:3, 3] - T[:3, 3] for x, T in zip(means, truth_tips)]
    return float(np.sqrt(np.mean(np.sum(np.square(err), axis=1))))


def tame_description(strain: bool = False) -> dict:
    """The default robot with priors and process rates that keep random shapes moderate; without
    its axial-strain states unless ``strain`` (the modal model alone)."""
    import yaml
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["prior_sigma"] = [3.0, 3.0, 1.0]
            e["process_sigma"] = [1.0, 1.0, 0.3]
            if not strain:
                e.pop("axial_strain_sigma", None)
                e.pop("axial_strain_process_sigma", None)
        else:
            e["prior_sigma"] = 0.5
            e["process_sigma"] = 0.2
    return d


def matched_recording(robot, steps: int, dt: float, seed: int, motion: str = "random_walk"):
    """Truth drawn from the estimators' own prior and process model, readings from their own
    measurement model with the described noise: the 'model matches' case."""
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    rng = np.random.default_rng(seed)
    layout = StateLayout(robot, motion=motion)
    suite = SensorSuite(layout)
    _, P0 = layout.prior()
    x = rng.multivariate_normal(np.zeros(layout.size), P0)
    sig = {n: s for m in suite.models for n, s in zip(m.names, m.sigma)}
    xs, zs, ts = [], [], []
    for k in range(steps):
        if k:
            F, Q = layout.process(dt)
            x = F @ x + rng.multivariate_normal(np.zeros(layout.size), Q)
        z = suite.predict(x)
        xs.append(x.copy())
        zs.append({n: v + rng.normal() * sig[n] for n, v in z.items()})
        ts.append(int(round(k * dt * 1e9)))
    return np.array(xs), zs, ts


def chi2_band(total_dof: int, count: int) -> tuple[float, float]:
    """95% band of the mean of ``count`` chi-square samples with ``total_dof`` degrees in all, per dof."""
    from iscr_fusion.evaluation.consistency import chi2_band as band
    return band(total_dof)


def wait_for_line(stream, text: str, timeout_s: float = 60.0) -> str:
    """Read a subprocess pipe until a line contains ``text`` (a readiness line); fail after a timeout.

    Reads the file descriptor directly (as ``Popen.communicate`` does), so nothing is left in a
    Python buffer; bytes after the matching line are kept for the next call on the same stream.
    """
    import os
    import select
    import time
    fd = stream.fileno()
    buf = _LEFTOVER.pop(fd, b"")
    deadline = time.monotonic() + timeout_s
    while True:
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            if text.encode() in line:
                _LEFTOVER[fd] = buf
                return line.decode(errors="replace")
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            raise AssertionError(f"no line with {text!r} within {timeout_s} s")
        chunk = os.read(fd, 65536)
        if not chunk:
            raise AssertionError(f"the stream ended before a line with {text!r}")
        buf += chunk


_LEFTOVER: dict[int, bytes] = {}
