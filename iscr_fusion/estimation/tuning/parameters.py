"""The noise-parameter model of ``tune``: which sigmas of a description a scale multiplies.

Every parameter is a scale ``exp(u)`` on a group of sigmas of the description, ``u`` bounded to
``|u| <= log(BOUND)`` (so a sigma can never become zero or negative):

* ``process``: one scale per coefficient group (``u_x``, ``u_y``, ``u_z``) of every segment's
  ``process_sigma``, one per revolute joint's ``process_sigma`` and one per segment's
  ``axial_strain_process_sigma`` (kind ``strain``; segments whose strain is estimated);
* ``sensors``: one scale per sensor group's ``sigma`` (a segment's strings, a segment's tendons;
  ``encoder_sigma`` of all joints), keeping the ratios within the group;
* ``bias``: one scale per segment's tendon ``bias_sigma`` (with ``tendon_bias`` only).

A process, strain or bias scale multiplies the standard deviations of its states' process noise
(state scales ``d``, shape (n,)); a sensor scale those of its group's readings (group scales ``r``,
shape (G,)).  A parameter that no reading of the recording depends on is :class:`Unseen`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..._typing import Array, IntArray
from ...kinematics.robot import Robot
from ..likelihood import Problem
from ..models import StateLayout

Kind = Literal["process", "strain", "sensors", "bias"]
"""What a scale multiplies: process noise of curvature or joint states, of an axial strain, a
sensor group's reading noise, or tendon-bias rates."""

BOUND = 1e3
"""A scale stays within ``[1 / BOUND, BOUND]`` times the hand-set sigma (``|u| <= log(BOUND)``)."""


@dataclass(frozen=True, eq=False)
class NoiseParameter:
    """One scale of the description's sigmas.

    Parameters
    ----------
    name : str
        As shown (``seg1 process_sigma u_x``, ``seg2 tendons sigma``, ``encoders encoder_sigma``).
    kind : Kind
        ``process``, ``strain``, ``sensors`` or ``bias``.
    element : str
        The segment or joint (``encoders`` for the encoder group).
    component : int
        0, 1, 2 for a segment's ``u_x``, ``u_y``, ``u_z`` coefficient group; else -1.
    states : IntArray
        Estimation-state indices whose process noise it scales, shape (m,) (empty for a sensor group).
    group : int
        The sensor-group index it scales (``Problem.group_names``), or -1.
    sigmas : Array
        The hand-set sigmas it scales, shape (k,), in :attr:`unit` (per coefficient for a segment's
        process noise).
    unit : str
        Their unit (``1/m/sqrt(s)``, ``rad/s^1.5``, ``m``, ...).
    key : str
        The description key of those sigmas (``process_sigma``, ``axial_strain_process_sigma``,
        ``sigma``, ``bias_sigma``, ``encoder_sigma``).
    entries : tuple of str
        The description entries that hold them, one per sigma (a segment's process component: the
        segment once, its ``key`` being a 3-vector; a sensor group: its strings, tendons or joints).
    """

    name: str
    kind: Kind
    element: str
    component: int
    states: IntArray
    group: int
    sigmas: Array
    unit: str
    key: str
    entries: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Unseen:
    """A parameter that no reading of the recording depends on (left out of the fit).

    Parameters
    ----------
    parameter : NoiseParameter
        The parameter.
    missing : str or None
        The readings the recording lacks (``encoder readings of j1``, ``readings of seg1 tendons``);
        None when the estimator has no state it scales (tendon biases without ``tendon_bias``).
    """

    parameter: NoiseParameter
    missing: str | None


def parameters(layout: StateLayout, problem: Problem, kinds: set[str]) -> tuple[list[NoiseParameter], list[Unseen]]:
    """The noise parameters of ``kinds`` in description order, and those no reading depends on.

    Parameters
    ----------
    layout : StateLayout
        The estimation state (robot, motion model, biases, strains).
    problem : Problem
        The recording's readings, grouped (its ``counts`` say which groups have readings).
    kinds : set of str
        Among ``process`` (with the strains), ``sensors``, ``bias``.

    Returns
    -------
    params : list of NoiseParameter
        The parameters some reading depends on.
    unseen : list of Unseen
        The others.
    """
    robot = layout.robot
    cv = layout.motion == "constant_velocity"
    counts = dict(zip(problem.group_names, problem.counts.tolist()))
    encoder_counts = _encoder_counts(problem, robot)
    out: list[NoiseParameter] = []
    unseen: list[Unseen] = []

    def add(p: NoiseParameter, seen: bool, missing: str | None) -> None:
        if seen:
            out.append(p)
        else:
            unseen.append(Unseen(p, missing))

    for e in robot.elements:
        if e in robot.joints:
            if "process" in kinds:
                add(_joint_process(layout, e.name, cv), bool(encoder_counts.get(e.name, 0)),
                    f"encoder readings of {e.name}")
            continue
        seg = robot.segment(e.name)
        paths_seen = bool(counts.get(f"{seg.name} strings", 0) + counts.get(f"{seg.name} tendons", 0))
        if "process" in kinds:
            for p in _segment_process(layout, seg.name, cv):
                add(p, paths_seen, f"string or tendon readings of {seg.name}")
        if "process" in kinds and seg.name in layout.strain_index:
            p = NoiseParameter(f"{seg.name} axial_strain_process_sigma", "strain", seg.name, -1,
                               np.array([layout.strain_index[seg.name]], dtype=np.int64), -1,
                               np.array([seg.axial_strain_process_sigma]), "1/sqrt(s)",
                               "axial_strain_process_sigma", (seg.name,))
            add(p, paths_seen, f"string or tendon readings of {seg.name}")
        if "sensors" in kinds:
            for kind, paths in (("strings", seg.strings), ("tendons", seg.tendons)):
                if not len(paths):
                    continue
                group = f"{seg.name} {kind}"
                p = NoiseParameter(f"{group} sigma", "sensors", seg.name, -1, np.zeros(0, dtype=np.int64),
                                   problem.group_names.index(group), paths.sigmas.copy(), "m", "sigma",
                                   tuple(q.name for q in paths.paths))
                add(p, bool(counts[group]), f"readings of {group}")
        if "bias" in kinds:
            have = [q for q in seg.tendons.paths if q.bias_sigma is not None]
            if not have:
                continue
            p = NoiseParameter(f"{seg.name} tendons bias_sigma", "bias", seg.name, -1,
                               np.array([layout.bias_index[q.name] for q in have if q.name in layout.bias_index],
                                        dtype=np.int64), -1,
                               np.array([float(q.bias_sigma) for q in have if q.bias_sigma is not None]),
                               "m/sqrt(s)", "bias_sigma", tuple(q.name for q in have))
            if not layout.tendon_bias:
                unseen.append(Unseen(p, None))
            else:
                add(p, bool(counts.get(f"{seg.name} tendons", 0)), f"readings of {seg.name} tendons")
    if "sensors" in kinds and robot.joints:
        p = NoiseParameter("encoders encoder_sigma", "sensors", "encoders", -1, np.zeros(0, dtype=np.int64),
                           problem.group_names.index("encoders"), np.array([j.encoder_sigma for j in robot.joints]),
                           "rad", "encoder_sigma", tuple(j.name for j in robot.joints))
        add(p, bool(counts["encoders"]), "encoder readings")
    return out, unseen


def _joint_process(layout: StateLayout, name: str, cv: bool) -> NoiseParameter:
    """A revolute joint's ``process_sigma`` (its angle, and its rate under constant velocity)."""
    start = layout.robot.slices[name].start
    states = np.array([start] + ([start + layout.n_q] if cv else []), dtype=np.int64)
    sigma = np.atleast_1d(layout.robot.element(name).process_sigma).astype(float)
    return NoiseParameter(f"{name} process_sigma", "process", name, -1, states, -1, sigma, _unit(cv, "rad"),
                          "process_sigma", (name,))


def _segment_process(layout: StateLayout, name: str, cv: bool) -> list[NoiseParameter]:
    """A segment's ``process_sigma``, one parameter per coefficient group with modes."""
    seg = layout.robot.segment(name)
    sl = layout.robot.slices[name]
    n = layout.n_q
    out = []
    start = sl.start
    for c, (axis, k) in enumerate(zip("xyz", seg.modes)):
        if k == 0:
            continue
        idx = np.arange(start, start + k)
        start += k
        states = np.concatenate([idx, idx + n]) if cv else idx
        out.append(NoiseParameter(f"{name} process_sigma u_{axis}", "process", name, c, states.astype(np.int64), -1,
                                  seg.process_sigma[idx - sl.start], _unit(cv, "1/m"), "process_sigma", (name,)))
    return out


def _unit(cv: bool, base: str) -> str:
    """A process noise's unit: ``base/sqrt(s)`` (random walk) or ``base/s^1.5`` (constant velocity)."""
    return f"{base}/s^1.5" if cv else f"{base}/sqrt(s)"


def _encoder_counts(problem: Problem, robot: Robot) -> dict[str, int]:
    """Encoder readings of each joint in the recording."""
    out: dict[str, int] = {}
    joints = set(robot.joint_names)
    for st in problem.steps:
        for model, names, _, _ in st.groups:
            if model.kind == "encoders":
                for nm in names:
                    if nm in joints:
                        out[nm] = out.get(nm, 0) + 1
    return out


def scales(layout: StateLayout, n_groups: int, params: list[NoiseParameter], u: Array) -> tuple[Array, Array]:
    """The state and sensor-group scales of log-scales ``u``.

    Parameters
    ----------
    layout : StateLayout
        The estimation state (``layout.size`` states).
    n_groups : int
        Sensor groups ``G``.
    params : list of NoiseParameter
        The parameters ``u`` belongs to, shape (p,).
    u : Array
        Log-scales, shape (p,).

    Returns
    -------
    d : Array
        ``d_i = exp(u_p)`` for the states ``i`` of each process, strain or bias parameter ``p``, else 1;
        shape (n,).
    r : Array
        ``r_g = exp(u_p)`` for the group ``g`` of each sensor parameter ``p``, else 1; shape (G,).
    """
    d = np.ones(layout.size)
    r = np.ones(n_groups)
    for p, ui in zip(params, u):
        if p.kind == "sensors":
            r[p.group] = np.exp(ui)
        else:
            d[p.states] = np.exp(ui)
    return d, r


def masks(layout: StateLayout, n_groups: int, params: list[NoiseParameter]) -> tuple[Array, Array]:
    """Per parameter, the states and the sensor groups its scale multiplies (0/1).

    Returns
    -------
    state_masks : Array
        Shape (p, n): 1 where parameter ``p`` scales state ``i``'s process noise.
    group_masks : Array
        Shape (p, G): 1 where parameter ``p`` scales group ``g``'s reading noise.
    """
    sm = np.zeros((len(params), layout.size))
    gm = np.zeros((len(params), n_groups))
    for i, p in enumerate(params):
        if p.kind == "sensors":
            gm[i, p.group] = 1.0
        else:
            sm[i, p.states] = 1.0
    return sm, gm
