"""Allowed ranges of every number and count of a robot description (``datasets/README.md`` section 2).

The YAML validator (:mod:`~iscr_fusion.kinematics.description`) checks types and signs; this
module bounds the values and the sizes, so that no description makes the kinematics overflow
(a length of 1e308, a radius of 1e300) or allocate without limit (a million modes, 1e12
helix turns, 1e9 Magnus steps).  :func:`check_limits` runs on the normalised description
(defaults filled in) and names the first field out of range, with its range and unit.

The sizes that drive memory and time are the state size ``n`` (the EKF is ``O(n^3)`` per
message and every estimate stores an ``n x n`` covariance) and the quadrature arrays of the
string and tendon lengths (``paths x nodes x 3 x coefficients`` numbers per segment).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..conventions import MAX_PATHS  # strings, and tendons, per segment (also bounds design --strings)
from ..errors import RobotDescriptionError


class Range(NamedTuple):
    """Allowed values ``lo < v <= hi`` (``lo <= v`` when ``closed``) of one field, in ``unit``."""

    lo: float
    hi: float
    unit: str = ""
    closed: bool = False

    def problem(self, v: float) -> str | None:
        """None when ``v`` is allowed, else what is wrong with it."""
        ok = (self.lo <= v if self.closed else self.lo < v) and v <= self.hi
        if ok:
            return None
        unit = f" {self.unit}" if self.unit else ""
        return f"must be {'>=' if self.closed else '>'} {self.lo:g} and <= {self.hi:g}{unit}, got {v:g}"


class Symmetric(NamedTuple):
    """Allowed values ``|v| <= bound`` of one field, in ``unit``."""

    bound: float
    unit: str = ""

    def problem(self, v: float) -> str | None:
        """None when ``v`` is allowed, else what is wrong with it."""
        if abs(v) <= self.bound:
            return None
        return f"must be within +-{self.bound:g}{' ' + self.unit if self.unit else ''}, got {v:g}"


# ------------------------------------------------------------------ values
LENGTH = Range(1e-4, 100.0, "m")
"""Segment length."""
RADIUS = Range(1e-6, 1.0, "m")
"""Routing radius of a parallel or helical path."""
PHASE_DEG = Symmetric(3600.0, "deg")
"""Routing phase."""
TURNS = Symmetric(100.0, "revolutions")
"""Helix turns over the segment."""
TABLE_OFFSET = Symmetric(1.0, "m")
"""Entries of a table routing's ``rx`` and ``ry``."""
READING_SIGMA = Range(1e-9, 1.0, "m")
"""Noise std of a string or tendon reading, and a tendon's ``bias_sigma``."""
ENCODER_SIGMA = Range(1e-9, 10.0, "rad")
"""Noise std of a revolute encoder."""
JOINT_PRIOR_SIGMA = Range(1e-9, 1e3, "rad")
JOINT_PROCESS_SIGMA = Range(1e-9, 1e3, "rad/sqrt(s)")
COEFF_PRIOR_SIGMA = Range(1e-9, 1e4, "1/m")
"""Prior std of a modal coefficient (1e4 1/m is a bend radius of 0.1 mm)."""
COEFF_PROCESS_SIGMA = Range(1e-9, 1e4, "(1/m)/sqrt(s)")
"""Random-walk rate of one modal coefficient."""
STRAIN_SIGMA = Range(1e-9, 0.5)
"""Prior std of a segment's mean axial strain (dimensionless)."""
STRAIN_PROCESS_SIGMA = Range(1e-12, 0.5, "1/sqrt(s)")
"""Random-walk rate of a segment's mean axial strain."""
ORIGIN_XYZ = Symmetric(100.0, "m")
ORIGIN_RPY = Symmetric(100.0, "rad")
STIFFNESS = Range(1e-12, 1e12, "N m^2 or N")

# ------------------------------------------------------------------ counts and sizes
MAX_CHAIN_ELEMENTS = 32
MAX_MODES = 16
"""Chebyshev terms per curvature component."""
MAX_STATE_SIZE = 128
"""Revolute joints plus every segment's coefficients."""
MAX_TABLE_POINTS = 1024
MAX_MAGNUS_STEPS = 1024
MAX_QUADRATURE_ORDER = 64
MAX_NAME_LENGTH = 256
"""Characters of a name, a frame or a topic."""
MAX_QUADRATURE_NUMBERS = 1 << 24
"""Numbers in the precomputed length quadrature of the whole robot (``paths x nodes x 3 x
coefficients`` summed over segments and sensor kinds; 2^24 numbers are 128 MiB)."""


def _fail(where: str, msg: str) -> None:
    raise RobotDescriptionError(f"{where}: {msg}")


def _value(where: str, v: float, rule: Range | Symmetric) -> None:
    p = rule.problem(float(v))
    if p is not None:
        _fail(where, p)


def _values(where: str, vs: list[float], rule: Range | Symmetric) -> None:
    for i, v in enumerate(vs):
        p = rule.problem(float(v))
        if p is not None:
            _fail(f"{where}[{i}]", p)


def _name(where: str, v: Any) -> None:
    if isinstance(v, str) and len(v) > MAX_NAME_LENGTH:
        _fail(where, f"longer than {MAX_NAME_LENGTH} characters")


def quadrature_nodes(path: dict[str, Any], length: float, order: int) -> int:
    """Gauss–Legendre nodes of one path's length integral (as :class:`~iscr_fusion.kinematics.routing.PathSet`
    places them: ``order`` per panel; panels from the helix turns or the table knots)."""
    end = float(path["end"])
    if path["routing"] == "table":
        s = np.asarray(path["table"]["s"], dtype=float)
        panels = int(np.count_nonzero((s > 0.0) & (s < end))) + 1
    elif path["routing"] == "helical":
        panels = max(2, math.ceil(4 * abs(path["turns"]) * end / length) + 1)
    else:
        panels = 2
    return panels * order


def _check_path(p: dict[str, Any], where: str) -> None:
    where = f"{where} ({p['name']})"
    _name(f"{where}.name", p["name"])
    if p["routing"] in ("parallel", "helical"):
        _value(f"{where}.radius", p["radius"], RADIUS)
        _value(f"{where}.phase_deg", p["phase_deg"], PHASE_DEG)
        if p["routing"] == "helical":
            _value(f"{where}.turns", p["turns"], TURNS)
    else:
        t = p["table"]
        if len(t["s"]) > MAX_TABLE_POINTS:
            _fail(f"{where}.table.s", f"more than {MAX_TABLE_POINTS} points ({len(t['s'])})")
        _values(f"{where}.table.rx", t["rx"], TABLE_OFFSET)
        _values(f"{where}.table.ry", t["ry"], TABLE_OFFSET)
    _value(f"{where}.sigma", p["sigma"], READING_SIGMA)
    if "bias_sigma" in p:
        _value(f"{where}.bias_sigma", p["bias_sigma"], READING_SIGMA)


def check_limits(d: dict[str, Any]) -> None:
    """Bound every value and size of a normalised description (``RobotDescriptionError`` naming
    the field, its range and its unit; see the module docstring)."""
    for key in ("name", "base_frame"):
        _name(key, d[key])
    for key, topic in d["topics"].items():
        _name(f"topics.{key}", topic)
    if d["topics"]["strings"] == d["topics"]["joints"]:
        _fail("topics", f"strings and joints must be different topics, both are {d['topics']['strings']!r}")
    chain = d["chain"]
    if len(chain) > MAX_CHAIN_ELEMENTS:
        _fail("chain", f"more than {MAX_CHAIN_ELEMENTS} elements ({len(chain)})")
    state = 0
    numbers = 0
    for i, e in enumerate(chain):
        where = f"chain[{i}] ({e['name']})"
        _name(f"chain[{i}].name", e["name"])
        _values(f"{where}.origin", e["origin"][:3], ORIGIN_XYZ)
        for k, v in enumerate(e["origin"][3:]):
            _value(f"{where}.origin[{k + 3}]", v, ORIGIN_RPY)
        if e["type"] == "revolute":
            _value(f"{where}.encoder_sigma", e["encoder_sigma"], ENCODER_SIGMA)
            _value(f"{where}.process_sigma", e["process_sigma"], JOINT_PROCESS_SIGMA)
            _value(f"{where}.prior_sigma", e["prior_sigma"], JOINT_PRIOR_SIGMA)
            state += 1
            continue
        _value(f"{where}.length", e["length"], LENGTH)
        if max(e["modes"]) > MAX_MODES:
            _fail(f"{where}.modes", f"at most {MAX_MODES} terms per component, got {e['modes']}")
        _values(f"{where}.prior_sigma", e["prior_sigma"], COEFF_PRIOR_SIGMA)
        _values(f"{where}.process_sigma", e["process_sigma"], COEFF_PROCESS_SIGMA)
        if "axial_strain_sigma" in e:
            _value(f"{where}.axial_strain_sigma", e["axial_strain_sigma"], STRAIN_SIGMA)
            _value(f"{where}.axial_strain_process_sigma", e["axial_strain_process_sigma"], STRAIN_PROCESS_SIGMA)
        for k, v in e["stiffness"].items():
            _value(f"{where}.stiffness.{k}", v, STIFFNESS)
        if e["magnus_steps"] > MAX_MAGNUS_STEPS:
            _fail(f"{where}.magnus_steps", f"must be <= {MAX_MAGNUS_STEPS}, got {e['magnus_steps']}")
        if e["quadrature_order"] > MAX_QUADRATURE_ORDER:
            _fail(f"{where}.quadrature_order", f"must be <= {MAX_QUADRATURE_ORDER}, got {e['quadrature_order']}")
        n_c = sum(e["modes"])
        state += n_c
        for kind in ("strings", "tendons"):
            paths = e[kind]
            if len(paths) > MAX_PATHS:
                _fail(f"{where}.{kind}", f"more than {MAX_PATHS} per segment ({len(paths)})")
            for j, p in enumerate(paths):
                _check_path(p, f"{where}.{kind}[{j}]")
            if paths:
                nodes = max(quadrature_nodes(p, e["length"], e["quadrature_order"]) for p in paths)
                numbers += len(paths) * nodes * 3 * n_c
    if state > MAX_STATE_SIZE:
        _fail("chain", f"the state would have {state} entries (joints plus coefficients); at most {MAX_STATE_SIZE}")
    if numbers > MAX_QUADRATURE_NUMBERS:
        _fail("chain", f"the string and tendon length quadrature would hold {numbers:,} numbers "
                       f"(paths x nodes x 3 x coefficients); at most {MAX_QUADRATURE_NUMBERS:,}: fewer turns, "
                       "table points, modes or a lower quadrature_order")
