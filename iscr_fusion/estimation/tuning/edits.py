"""The description values a tuning changes, as typed edits, and a description with edits applied.

The estimation layer says *what* changes (:func:`noise_edits`, :func:`description_edits`);
:func:`apply_edits` sets edits in a description tree: a plain mapping here (:func:`edited`, the
tuned :class:`~iscr_fusion.kinematics.robot.Robot`), or the round-trip YAML document that
``io.descriptions.write_edits`` writes back keeping every other line.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, MutableMapping, Sequence
from typing import Any

from ...kinematics.robot import Robot
from .parameters import NoiseParameter
from .result import DescriptionEdit

ELEMENT_KEYS = ("modes", "prior_sigma", "process_sigma", "encoder_sigma", "axial_strain_process_sigma")
"""The keys of a chain element that ``tune`` (and ``tune --pin``) may change."""
PATH_KEYS = ("sigma", "bias_sigma")
"""The keys of a string or tendon that ``tune`` may change."""


def noise_edits(robot: Robot, scaled: Sequence[tuple[NoiseParameter, float]], motion: str) -> list[DescriptionEdit]:
    """The description values that change when each parameter's sigmas are multiplied by its scale.

    Parameters
    ----------
    robot : Robot
        The hand-set robot (its validated ``description``).
    scaled : sequence of (NoiseParameter, float)
        Each parameter with its scale ``s``: every sigma it holds becomes ``s`` times the hand-set one.
    motion : str
        The motion model (an edit of the top-level ``motion`` where it differs).

    Returns
    -------
    list of DescriptionEdit
        One per value that differs from the hand-set one (a segment's ``process_sigma`` as its
        3-vector, components without a parameter unchanged), then ``motion``.
    """
    out: list[DescriptionEdit] = []
    segment_process: dict[str, list[float]] = {}
    for p, s in scaled:
        if p.component >= 0:  # one coefficient group of a segment's process_sigma 3-vector
            base = segment_process.setdefault(p.element, list(_element(robot.description, p.element)[p.key]))
            base[p.component] = float(base[p.component] * s)
        else:
            out += [DescriptionEdit(name, p.key, _own(robot, name, p.key, float(v), float(s)))
                    for name, v in zip(p.entries, p.sigmas)]
    out += [DescriptionEdit(name, "process_sigma", tuple(v)) for name, v in segment_process.items()]
    if motion != robot.description.get("motion", "random_walk"):
        out.append(DescriptionEdit("", "motion", motion))
    return [e for e in out if not _same(_entry(robot.description, e).get(e.key), e.value)]


OWN_FLOOR = 0.01
"""A string's own sigma is at least this share of its tuned effective sigma (below: a mechanics
prior's discrepancy alone would exceed what the recording shows)."""


def _own(robot: Robot, name: str, key: str, effective: float, scale: float) -> float:
    """The ``sigma`` to write when the effective reading std ``effective`` is scaled by ``scale``.

    A mechanics prior's discrepancy ``d`` of the string adds in quadrature to its own ``sigma``
    when the description is loaded (``docs/prior.md``): the own part of the scaled effective std,
    ``sqrt(scale^2 sigma^2 + (scale^2 - 1) d^2)`` (at least :data:`OWN_FLOOR` of it), is written;
    without a discrepancy, ``scale * effective``."""
    d = robot.description.get("prior", {}).get("discrepancy", {}).get("strings", {}).get(name, 0.0) \
        if key == "sigma" else 0.0
    if not d:
        return effective * scale
    own = float(_entry(robot.description, DescriptionEdit(name, key, 0.0))[key])
    if scale == 1.0:
        return own
    v = scale**2 * own**2 + (scale**2 - 1.0) * d**2
    return float(max(v, (OWN_FLOOR * scale * effective) ** 2) ** 0.5)


def description_edits(before: dict[str, Any], after: dict[str, Any]) -> list[DescriptionEdit]:
    """The values of :data:`ELEMENT_KEYS`, :data:`PATH_KEYS` and ``motion`` that differ between two
    validated descriptions of the same chain (``after``'s values)."""
    out: list[DescriptionEdit] = []
    if before.get("motion") != after.get("motion"):
        out.append(DescriptionEdit("", "motion", after["motion"]))
    for e0, e1 in zip(before["chain"], after["chain"]):
        out += [DescriptionEdit(e1["name"], key, _value(e1[key])) for key in ELEMENT_KEYS
                if key in e1 and e0.get(key) != e1[key]]
        for kind in ("strings", "tendons"):
            for p0, p1 in zip(e0.get(kind, []), e1.get(kind, [])):
                out += [DescriptionEdit(p1["name"], key, _value(p1[key])) for key in PATH_KEYS
                        if key in p1 and p0.get(key) != p1[key]]
    return out


def apply_edits(description: MutableMapping[str, Any], edits: Sequence[DescriptionEdit],
                node: Callable[[DescriptionEdit], Any] | None = None) -> None:
    """Set every edit in ``description`` (in place).

    Parameters
    ----------
    description : mutable mapping
        A description tree: a plain ``dict`` or a round-trip YAML document (its mappings are dicts).
    edits : sequence of DescriptionEdit
        Applied in order (a later edit of the same key wins).
    node : callable, optional
        The value to store for an edit (default: the value itself, tuples as lists); the YAML
        writer passes one that rounds numbers and writes flow sequences.

    Raises
    ------
    KeyError
        For an entry the description does not have.
    """
    for e in edits:
        _entry(description, e)[e.key] = node(e) if node is not None else _plain(e.value)


def edited(robot: Robot, edits: Sequence[DescriptionEdit]) -> Robot:
    """``robot`` with ``edits`` applied to a copy of its description (validated again)."""
    d = copy.deepcopy(robot.description)
    apply_edits(d, edits)
    return Robot.from_dict(d)


def _entry(description: MutableMapping[str, Any], edit: DescriptionEdit) -> MutableMapping[str, Any]:
    """The mapping an edit sets its key in: the top level, a string or tendon (:data:`PATH_KEYS`),
    or a chain element."""
    if edit.name == "":
        return description
    if edit.key in PATH_KEYS:
        for e in description.get("chain", []):
            for kind in ("strings", "tendons"):
                for p in e.get(kind, []) or []:
                    if isinstance(p, dict) and p.get("name") == edit.name:
                        return p
        raise KeyError(f"no string or tendon named {edit.name!r}")
    return _element(description, edit.name)


def _element(description: MutableMapping[str, Any], name: str) -> MutableMapping[str, Any]:
    """The chain element (joint or segment) called ``name``."""
    for e in description.get("chain", []):
        if e.get("name") == name:
            out: MutableMapping[str, Any] = e
            return out
    raise KeyError(f"no chain element named {name!r}")


def _value(v: Any) -> float | tuple[float, ...] | str:
    """A description value as an edit holds it (lists as tuples)."""
    out: float | tuple[float, ...] | str = tuple(v) if isinstance(v, list) else v
    return out


def _plain(v: float | tuple[float, ...] | str) -> Any:
    """An edit's value as a plain description holds it (tuples as lists)."""
    return list(v) if isinstance(v, tuple) else v


def _same(current: Any, value: float | tuple[float, ...] | str) -> bool:
    """Whether a description value already equals an edit's."""
    return bool(_value(current) == value)
