"""Simulated recordings (``iscr-fusion simulate``): truth, readings, noise, faults, bag output.

Truth kinds
-----------
* ``modal``: the modal model itself: joint angles and coefficients follow smooth random
  trajectories (sums of three sinusoids of 0.03–0.3 Hz), or, with ``truth_motion="random_walk"``,
  the estimators' own random-walk process model (for consistency tests).
* ``cosserat``: a quasi-static Cosserat rod per segment under the scenario's tendon tensions and
  tip loads (:mod:`iscr_fusion.simulation.cosserat`), with shear and extension: *not* the modal model.

Readings of every string and tendon are integrated along the routing path ``p + R r`` of the
truth backbone, from its strains (``|d(p + R r)/ds| = |v + u x r + r'|``), never from modal
coefficients of the estimator; then ``z = l - l_straight`` plus Gaussian noise of the described
``sigma``, with optional outliers (a reading replaced by ``z +- U(30, 100) sigma``), dropouts
(a reading left out of its message) and a random-walk tendon bias (``bias_sigma``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array, IntArray
from ..conventions import TRUTH_FRAMES_PER_SEGMENT
from ..errors import IscrFusionError
from ..estimation.models import StateLayout
from ..kinematics.basis import curvature_basis
from ..kinematics.robot import Revolute, Robot
from ..resources import scenario_file
from .cosserat import CosseratRobot, path_lengths
from .scenario import Scenario

T0_NS = 1_700_000_000_000_000_000
"""Stamp [ns] of the first message of a simulated recording."""
DEFAULT_SCENARIO = "unloaded_motion"
"""The shipped scenario a Cosserat truth uses when none is given."""
MODAL_NODES = 201
"""Arc-length nodes per segment at which a modal truth's strains are sampled for the readings."""
MIN_RK4_STEPS = 50
"""RK4 steps per segment of the Cosserat truth: at least this, a multiple of the frame spacing."""
COSSERAT_BATCH = 128
"""Time samples solved together by the Cosserat truth (progress is reported per batch)."""
MAX_SIMULATION_BYTES = 3 << 29
"""Largest estimated memory of one simulation (1.5 GiB; :func:`simulation_bytes`)."""
BYTES_PER_TRUTH_FRAME = 400
"""Memory per truth backbone frame while a recording is simulated and written [bytes, measured]."""


def simulation_bytes(robot: Robot, duration: float, rate: float, joint_rate: float | None,
                     frames_per_segment: int) -> int:
    """Estimated peak memory of :func:`simulate` [bytes]: per time sample, the truth strains at
    :data:`MODAL_NODES` nodes per segment (``u`` and ``v``, 3 doubles each) and the truth backbone
    frames (:data:`BYTES_PER_TRUTH_FRAME` each, with their messages)."""
    samples = len(_grid(duration, rate)) + len(_grid(duration, joint_rate or rate))
    segs = max(len(robot.segments), 1)
    per_sample = segs * (2 * MODAL_NODES * 3 * 8 + frames_per_segment * BYTES_PER_TRUTH_FRAME)
    return samples * per_sample


def check_size(robot: Robot, duration: float, rate: float, joint_rate: float | None = None,
               frames_per_segment: int = TRUTH_FRAMES_PER_SEGMENT) -> None:
    """Refuse (``IscrFusionError``) a simulation whose memory would exceed :data:`MAX_SIMULATION_BYTES`."""
    if not all(np.isfinite(v) and v > 0 for v in (duration, rate, joint_rate or rate)):
        raise IscrFusionError("duration and rates must be finite and > 0")
    if duration * max(rate, joint_rate or rate) > 1e9:
        raise IscrFusionError(f"{duration:g} s at {max(rate, joint_rate or rate):g} Hz is more than 1e9 samples")
    need = simulation_bytes(robot, duration, rate, joint_rate, frames_per_segment)
    if need > MAX_SIMULATION_BYTES:
        raise IscrFusionError(f"{duration:g} s at {rate:g} Hz with {frames_per_segment} truth frames per segment "
                              f"would need about {need / 2**30:.1f} GiB (at most {MAX_SIMULATION_BYTES / 2**30:g}): "
                              "simulate a shorter --duration, a lower --rate or fewer --frames-per-segment")


@dataclass
class Simulation:
    """A simulated recording, before writing.

    Times are integer ns.  ``strings`` and ``joints`` are lists of (t_ns, {name: reading}).
    ``truth_backbone`` holds, at each strings time, ``frames_per_segment`` frames per segment.
    ``truth_state`` (modal truth only) is the true robot state at each strings time.
    """

    robot: Robot
    truth: str
    strings: list[tuple[int, dict[str, float]]]
    joints: list[tuple[int, dict[str, float]]]
    string_times: IntArray
    truth_tip: Array
    truth_backbone: Array
    truth_state: Array | None = None
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    truth_bias: dict[str, Array] = field(default_factory=dict)  # tendon -> bias [m] at the joints times


def _smooth_trajectories(robot: Robot, t: Array, rng: np.random.Generator, bend_deg: float) -> Array:
    x = np.zeros((len(t), robot.state_size))
    for e in robot.elements:
        sl = robot.slices[e.name]
        if isinstance(e, Revolute):
            amps = np.array([0.25])
        else:
            kappa = np.deg2rad(bend_deg) / e.length
            amps = np.array([kappa * (1.0 if k == 0 else 0.3) if axis < 2 else 0.1 * kappa
                             for axis, n in enumerate(e.modes) for k in range(n)])
        for j, a in zip(range(sl.start, sl.stop), amps):
            f = rng.uniform(0.03, 0.3, 3)
            ph = rng.uniform(0, 2 * np.pi, 3)
            w = rng.uniform(0.3, 1.0, 3)
            w /= w.sum()
            x[:, j] = a * (w[None, :] * np.sin(2 * np.pi * f[None, :] * t[:, None] + ph[None, :])).sum(axis=1)
    return x


def _random_walk_trajectory(robot: Robot, t: Array, rng: np.random.Generator) -> Array:
    layout = StateLayout(robot, axial_strain=False)
    _, P0 = layout.prior()
    x = np.zeros((len(t), robot.state_size))
    x[0] = rng.normal(size=robot.state_size) * np.sqrt(np.diag(P0)) * 0.3
    for k in range(1, len(t)):
        _, Q = layout.process(t[k] - t[k - 1])
        x[k] = x[k - 1] + rng.normal(size=robot.state_size) * np.sqrt(np.diag(Q))
    return x


def _grid(duration: float, rate: float) -> Array:
    n = int(np.floor(duration * rate + 1e-9)) + 1
    return np.arange(n) / rate


def simulate(robot: Robot, duration: float = 10.0, rate: float = 50.0, seed: int = 0, truth: str = "modal",
             scenario: Scenario | None = None, joint_rate: float | None = None, outlier_rate: float = 0.0,
             dropout_rate: float = 0.0, tendon_bias: bool = False,
             frames_per_segment: int = TRUTH_FRAMES_PER_SEGMENT,
             truth_motion: str = "smooth", bend_deg: float = 50.0,
             progress: Callable[[int, int], None] | None = None) -> Simulation:
    """Simulate a recording (see the module docstring).

    Parameters
    ----------
    duration [s], rate [Hz] of the strings topic, joint_rate [Hz] of the joints topic (default: rate).
    truth : ``modal`` or ``cosserat``.  scenario : loads and motions (cosserat; joints also for modal).
    outlier_rate, dropout_rate : per-reading probabilities.  tendon_bias : random-walk bias on tendons
    that have ``bias_sigma``.  frames_per_segment : truth backbone frames per segment.
    """
    if truth not in ("modal", "cosserat"):
        raise IscrFusionError(f"--truth must be modal or cosserat, not {truth!r}")
    check_size(robot, duration, rate, joint_rate, frames_per_segment)
    if not (0 <= outlier_rate < 1 and 0 <= dropout_rate < 1):
        raise IscrFusionError("outlier and dropout rates must be in [0, 1)")
    if frames_per_segment < 2:
        raise IscrFusionError("frames per segment must be >= 2")
    rng = np.random.default_rng(seed)
    ts = _grid(duration, rate)
    tj = _grid(duration, joint_rate or rate)
    t_all = np.unique(np.concatenate([ts, tj]))
    i_s = np.searchsorted(t_all, ts)
    i_j = np.searchsorted(t_all, tj)
    joint_names = [j.name for j in robot.joints]
    sim_warnings: list[str] = []
    if truth == "cosserat" and scenario is None:
        scenario = Scenario.from_yaml(scenario_file(DEFAULT_SCENARIO))
    tau = scenario.warp(t_all) if scenario is not None else t_all  # the motion's own time (speedup)

    # ---------------------------------------------------------------- truth strains at nodes
    seg_u: list[Array] = []
    seg_v: list[Array] = []
    seg_frames: list[Array] = []
    nodes: list[Array] = []
    truth_state = None
    if truth == "modal":
        if truth_motion == "random_walk":
            x = _random_walk_trajectory(robot, t_all, rng)
        else:
            x = _smooth_trajectories(robot, tau, rng, bend_deg)
            if scenario is not None and scenario.joints:
                x[:, [robot.slices[n].start for n in joint_names]] = scenario.joints_at(joint_names, tau)
        truth_state = x
        joints = x[:, [robot.slices[n].start for n in joint_names]] if joint_names else np.zeros((len(t_all), 0))
        for seg in robot.segments:
            s = np.linspace(0.0, seg.length, MODAL_NODES)
            B = curvature_basis(s, seg.length, seg.modes)
            c = x[:, robot.slices[seg.name]]
            seg_u.append(np.einsum("kij,nj->nki", B, c))
            seg_v.append(np.broadcast_to([0.0, 0.0, 1.0], seg_u[-1].shape))
            nodes.append(s)
        bb = np.stack([robot.backbone(x[k], frames_per_segment) for k in i_s])
        tip = bb[:, -1]  # the tip is the last backbone frame
        if progress:
            progress(len(t_all), len(t_all))
    else:
        assert scenario is not None
        tendon_names = [p.name for seg in robot.segments for p in seg.tendons.paths]
        joints = scenario.joints_at(joint_names, tau) if joint_names else np.zeros((len(t_all), 0))
        tens = scenario.tensions_at(tendon_names, tau) if tendon_names else np.zeros((len(t_all), 0))
        F, M = scenario.force_at(tau), scenario.moment_at(tau)
        spacing = frames_per_segment - 1  # RK4 steps: a multiple of the truth-frame spacing
        steps = spacing * int(np.ceil(MIN_RK4_STEPS / spacing))
        rod = CosseratRobot(robot, steps=steps)
        sols = []
        batch = COSSERAT_BATCH
        for a in range(0, len(t_all), batch):
            b = min(len(t_all), a + batch)
            sols.append(rod.solve(joints[a:b], tens[a:b], F[a:b], M[a:b]))
            if progress:
                progress(b, len(t_all))
        if not all(s.converged.all() for s in sols):
            sim_warnings.append("the Cosserat shooting did not converge at some samples")
        every = steps // spacing
        for i in range(len(robot.segments)):
            nodes.append(sols[0].s[i])
            seg_u.append(np.concatenate([s.u[i] for s in sols]))
            seg_v.append(np.concatenate([s.v[i] for s in sols]))
            seg_frames.append(np.concatenate([s.frames[i] for s in sols])[:, ::every])
        bb = np.concatenate(seg_frames, axis=1)[i_s]
        tip = np.concatenate([s.tip for s in sols])[i_s]

    # ---------------------------------------------------------------- readings
    string_z: dict[str, Array] = {}
    tendon_z: dict[str, Array] = {}
    for seg, s, u, v in zip(robot.segments, nodes, seg_u, seg_v):
        straight_u = np.zeros((1,) + u.shape[1:])
        straight_v = np.broadcast_to([0.0, 0.0, 1.0], straight_u.shape)
        for kind, store in (("strings", string_z), ("tendons", tendon_z)):
            ps = seg.strings if kind == "strings" else seg.tendons
            if not len(ps):
                continue
            L = path_lengths(seg, kind, s, u, v) - path_lengths(seg, kind, s, straight_u, straight_v)
            for i, p in enumerate(ps.paths):
                store[p.name] = L[:, i]
    sigma = {p.name: p.sigma for seg in robot.segments for p in seg.strings.paths + seg.tendons.paths}
    sigma.update({j.name: j.encoder_sigma for j in robot.joints})
    counts = {"outliers": 0, "dropouts": 0}

    def noisy(name: str, z: Array) -> Array:
        out = z + rng.normal(size=z.shape) * sigma[name]
        if outlier_rate > 0:
            hit = rng.random(z.shape) < outlier_rate
            out[hit] += rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(30, 100, hit.sum()) * sigma[name]
            counts["outliers"] += int(hit.sum())
        return out

    truth_bias: dict[str, Array] = {}
    if tendon_bias:
        for seg in robot.segments:
            for p in seg.tendons.paths:
                if p.bias_sigma is not None:
                    root_dt = np.sqrt(np.diff(t_all, prepend=t_all[0]))
                    bias = np.cumsum(rng.normal(size=len(t_all)) * p.bias_sigma * root_dt)
                    tendon_z[p.name] = tendon_z[p.name] + bias
                    truth_bias[p.name] = bias[i_j]
    zs = {n: noisy(n, z[i_s]) for n, z in string_z.items()}
    zj = {n: noisy(n, z[i_j]) for n, z in tendon_z.items()}
    for i, n in enumerate(joint_names):
        zj[n] = noisy(n, joints[i_j, i])

    def messages(times: Array, data: dict[str, Array]) -> list[tuple[int, dict[str, float]]]:
        out = []
        names = list(data)
        for k, t in enumerate(times):
            keep = {n: float(data[n][k]) for n in names}
            if dropout_rate > 0:
                drop = [n for n in names if rng.random() < dropout_rate]
                counts["dropouts"] += len(drop)
                for n in drop:
                    keep.pop(n)
            out.append((T0_NS + int(round(t * 1e9)), keep))
        return out

    if scenario is not None:
        sim_warnings += scenario.warnings
    sim = Simulation(robot, truth, messages(ts, zs), messages(tj, zj) if zj else [],
                     T0_NS + np.round(ts * 1e9).astype(np.int64), tip, bb,
                     truth_state[i_s] if truth_state is not None else None, counts, sim_warnings, truth_bias)
    return sim
