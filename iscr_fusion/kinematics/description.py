"""Robot description (YAML, ``datasets/README.md`` section 2): parsing and validation.

Every error is a :class:`RobotDescriptionError` whose message names the offending field as a
path, e.g. ``chain[1] (seg1).strings[0] (seg1/s1).radius: must be > 0, got -0.01``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ..conventions import DEFAULT_TOPICS, MOTIONS
from ..errors import RobotDescriptionError
from ..safeio import read_text
from ..yamlio import cut, load_text, show
from .limits import check_limits

__all__ = ["DEFAULT_PRIOR_SIGMA", "DEFAULT_PROCESS_SIGMA", "RobotDescriptionError", "load_yaml",
           "validate_description"]

TOP_KEYS = {"name", "base_frame", "topics", "chain", "motion", "prior"}
TOPIC_KEYS = {"strings", "joints"}
REVOLUTE_KEYS = {"type", "name", "axis", "origin", "encoder_sigma", "process_sigma", "prior_sigma"}
CONTINUUM_KEYS = {"type", "name", "origin", "length", "modes", "prior_sigma", "process_sigma",
                  "stiffness", "strings", "tendons", "magnus_order", "magnus_steps", "quadrature_order", "design",
                  "axial_strain_sigma", "axial_strain_process_sigma", "rod"}
PATH_KEYS = {"name", "routing", "radius", "phase_deg", "turns", "end", "sigma", "table"}
TENDON_KEYS = PATH_KEYS | {"bias_sigma"}
STIFFNESS_KEYS = {"EI", "GJ", "EA", "GA"}
ROD_KEYS = {"density", "area"}
TABLE_KEYS = {"s", "rx", "ry"}
DESIGN_KEYS = {"radius", "min_spacing_deg", "max_turns", "min_end"}

DEFAULT_PRIOR_SIGMA = (10.0, 10.0, 2.0)
"""Prior std [1/m] of each coefficient of ``u_x, u_y, u_z`` when a segment gives none."""
DEFAULT_PROCESS_SIGMA = (3.0, 3.0, 1.0)
"""Random-walk rate [(1/m)/sqrt(s)] of each coefficient of ``u_x, u_y, u_z`` when a segment gives none."""
DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA = 1e-4
"""Random-walk rate [1/sqrt(s)] of a segment's mean axial strain when only ``axial_strain_sigma`` is given."""
DEFAULT_JOINT_PROCESS_SIGMA = 1.0
"""Random-walk rate [rad/sqrt(s)] of a revolute joint that gives none."""
DEFAULT_JOINT_PRIOR_SIGMA = float(np.pi)
"""Prior std [rad] of a revolute joint that gives none."""
DEFAULT_MAGNUS_ORDER = 4
DEFAULT_MAGNUS_STEPS = 16
DEFAULT_QUADRATURE_ORDER = 8


def _finite(v: Any) -> bool:
    """A YAML number (not a bool) that is finite as a float (a 400-digit integer is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


MAX_NAME = 256
"""Longest name [characters] of a robot, frame, element, string or tendon."""


def _show(v: Any) -> str:
    """A bounded ``repr`` of a YAML value for an error line (:func:`iscr_fusion.yamlio.show`: at
    most 60 characters, cut before the whole ``repr`` is built)."""
    return show(v)


def _fail(where: str, msg: str) -> NoReturn:
    raise RobotDescriptionError(f"{where}: {msg}")


def _check_keys(d: Any, allowed: set[str], where: str) -> None:
    if not isinstance(d, dict):
        _fail(where, f"must be a mapping, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            key = cut(str(k), 60)
            _fail(f"{where}.{key}" if where else key, f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _number(d: dict[str, Any], key: str, where: str, *, default: Any = ..., positive: bool = False,
            nonnegative: bool = False) -> float:
    if key not in d:
        if default is ...:
            _fail(f"{where}.{key}", "missing")
        return float(default)
    v = d[key]
    if not _finite(v):
        _fail(f"{where}.{key}", f"must be a finite number, got {_show(v)}")
    if positive and v <= 0:
        _fail(f"{where}.{key}", f"must be > 0, got {_show(v)}")
    if nonnegative and v < 0:
        _fail(f"{where}.{key}", f"must be >= 0, got {_show(v)}")
    return float(v)


def _vector(d: dict[str, Any], key: str, where: str, size: int, *, default: Any = ...,
            positive: bool = False) -> list[float]:
    if key not in d:
        if default is ...:
            _fail(f"{where}.{key}", "missing")
        return [float(x) for x in default]
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != size or not all(_finite(x) for x in v):
        _fail(f"{where}.{key}", f"must be a list of {size} finite numbers, got {_show(v)}")
    if positive and any(x <= 0 for x in v):
        _fail(f"{where}.{key}", f"every entry must be > 0, got {_show(v)}")
    return [float(x) for x in v]


def _name(d: dict[str, Any], where: str) -> str:
    n = d.get("name")
    if not isinstance(n, str) or not n:
        _fail(f"{where}.name", "missing or not a non-empty string")
    if not n.isprintable():
        _fail(f"{where}.name", f"must not contain control characters, got {_show(n)}")
    if len(n) > MAX_NAME:
        _fail(f"{where}.name", f"must be at most {MAX_NAME} characters, got {len(n)}: {_show(n)}")
    return n


def _validate_path(p: Any, where: str, length: float, tendon: bool) -> dict[str, Any]:
    if not isinstance(p, dict):
        _fail(where, "must be a mapping")
    name = _name(p, where)
    where = f"{where} ({name})"
    _check_keys(p, TENDON_KEYS if tendon else PATH_KEYS, where)
    routing = p.get("routing", "parallel")
    if routing not in ("parallel", "helical", "table"):
        _fail(f"{where}.routing", f"unknown routing {_show(routing)} (expected parallel, helical or table)")
    out: dict[str, Any] = {"name": name, "routing": routing}
    if routing in ("parallel", "helical"):
        out["radius"] = _number(p, "radius", where, positive=True)
        out["phase_deg"] = _number(p, "phase_deg", where, default=0.0)
        if routing == "helical":
            out["turns"] = _number(p, "turns", where)
        elif "turns" in p:
            _fail(f"{where}.turns", "only for helical routing")
        if "table" in p:
            _fail(f"{where}.table", "only for table routing")
    else:
        for k in ("radius", "phase_deg", "turns"):
            if k in p:
                _fail(f"{where}.{k}", "not used by table routing (give table: {s, rx, ry})")
        t = p.get("table")
        if t is None:
            _fail(f"{where}.table", "missing (table routing needs table: {s: [...], rx: [...], ry: [...]})")
        _check_keys(t, TABLE_KEYS, f"{where}.table")
        arrs = {}
        for k in ("s", "rx", "ry"):
            v = t.get(k)
            if not isinstance(v, list) or len(v) < 2 or not all(_finite(x) for x in v):
                _fail(f"{where}.table.{k}", "must be a list of at least 2 finite numbers")
            arrs[k] = [float(x) for x in v]
        if not (len(arrs["s"]) == len(arrs["rx"]) == len(arrs["ry"])):
            _fail(f"{where}.table", "s, rx and ry must have the same length")
        if np.any(np.diff(arrs["s"]) <= 0):
            _fail(f"{where}.table.s", "must be strictly increasing")
        end = _number(p, "end", where, default=length, positive=True)
        if arrs["s"][0] > 1e-12 or arrs["s"][-1] < min(end, length) - 1e-12:
            _fail(f"{where}.table.s", f"must cover [0, end] (got {arrs['s'][0]} .. {arrs['s'][-1]})")
        out["table"] = arrs
    out["end"] = _number(p, "end", where, default=length, positive=True)
    if out["end"] > length + 1e-12:
        _fail(f"{where}.end", f"must be <= the segment length {length}, got {out['end']}")
    out["sigma"] = _number(p, "sigma", where, positive=True)
    if tendon and "bias_sigma" in p:
        out["bias_sigma"] = _number(p, "bias_sigma", where, positive=True)
    return out


def _validate_design(d: Any, where: str, length: float) -> dict[str, Any]:
    """The optional ``design`` block of a segment: manufacturability bounds of ``iscr-fusion design``."""
    _check_keys(d, DESIGN_KEYS, where)
    out: dict[str, Any] = {}
    if "radius" in d:
        r = _vector(d, "radius", where, 2, positive=True)
        if r[0] > r[1]:
            _fail(f"{where}.radius", f"must be [min, max] with min <= max, got {r}")
        out["radius"] = r
    if "min_spacing_deg" in d:
        out["min_spacing_deg"] = _number(d, "min_spacing_deg", where, nonnegative=True)
        if out["min_spacing_deg"] >= 180.0:
            _fail(f"{where}.min_spacing_deg", f"must be < 180, got {out['min_spacing_deg']}")
    if "max_turns" in d:
        out["max_turns"] = _number(d, "max_turns", where, nonnegative=True)
    if "min_end" in d:
        out["min_end"] = _number(d, "min_end", where, positive=True)
        if out["min_end"] > length + 1e-12:
            _fail(f"{where}.min_end", f"must be <= the segment length {length}, got {out['min_end']}")
    return out


def validate_description(d: Any) -> dict[str, Any]:
    """Validate a description mapping and return it normalised (defaults filled in).

    Raises
    ------
    RobotDescriptionError
        naming the first invalid field.
    """
    _check_keys(d, TOP_KEYS, "")
    out: dict[str, Any] = {"name": d.get("name", "robot"), "base_frame": d.get("base_frame", "base")}
    if not isinstance(out["name"], str) or not isinstance(out["base_frame"], str) or not out["base_frame"]:
        _fail("name/base_frame", "must be strings")
    if not (out["name"].isprintable() and out["base_frame"].isprintable()):
        _fail("name/base_frame", "must not contain control characters")
    if max(len(out["name"]), len(out["base_frame"])) > MAX_NAME:
        _fail("name/base_frame", f"must be at most {MAX_NAME} characters")
    topics = dict(DEFAULT_TOPICS)
    if "topics" in d:
        _check_keys(d["topics"], TOPIC_KEYS, "topics")
        for k, v in d["topics"].items():
            if not isinstance(v, str) or not v.startswith("/") or not v.isprintable():
                _fail(f"topics.{k}", f"must be a topic name starting with '/', got {_show(v)}")
            topics[k] = v
    out["topics"] = topics
    out["motion"] = d.get("motion", MOTIONS[0])
    if out["motion"] not in MOTIONS:
        _fail("motion", f"must be one of {', '.join(MOTIONS)}, got {_show(out['motion'])}")
    chain = d.get("chain")
    if not isinstance(chain, list) or not chain:
        _fail("chain", "missing or empty (a list of revolute and continuum elements)")
    names: set[str] = set()

    def claim(name: str, where: str) -> None:
        if name in names:
            _fail(where, f"duplicate name {_show(name)}")
        names.add(name)

    elements = []
    for i, e in enumerate(chain):
        where = f"chain[{i}]"
        if not isinstance(e, dict):
            _fail(where, "must be a mapping")
        kind = e.get("type")
        if kind not in ("revolute", "continuum"):
            _fail(f"{where}.type", f"must be 'revolute' or 'continuum', got {_show(kind)}")
        name = _name(e, where)
        claim(name, f"{where}.name")
        where = f"{where} ({name})"
        if kind == "revolute":
            _check_keys(e, REVOLUTE_KEYS, where)
            axis = _vector(e, "axis", where, 3)
            if not (max(map(abs, axis)) <= 1e12 and np.linalg.norm(axis) >= 1e-12):
                _fail(f"{where}.axis", f"must be nonzero, with a norm below 1e12, got {axis}")
            elements.append({
                "type": "revolute", "name": name,
                "axis": list(np.asarray(axis) / np.linalg.norm(axis)),
                "origin": _vector(e, "origin", where, 6, default=[0.0] * 6),
                "encoder_sigma": _number(e, "encoder_sigma", where, positive=True),
                "process_sigma": _number(e, "process_sigma", where, default=DEFAULT_JOINT_PROCESS_SIGMA, positive=True),
                "prior_sigma": _number(e, "prior_sigma", where, default=DEFAULT_JOINT_PRIOR_SIGMA, positive=True),
            })
            continue
        _check_keys(e, CONTINUUM_KEYS, where)
        length = _number(e, "length", where, positive=True)
        modes = e.get("modes")
        if not isinstance(modes, list) or len(modes) != 3 or not all(
                isinstance(m, int) and not isinstance(m, bool) for m in modes):
            _fail(f"{where}.modes", f"must be a list of 3 integers [n_x, n_y, n_z], got {_show(modes)}")
        if any(m < 0 for m in modes):
            _fail(f"{where}.modes", f"mode counts must be >= 0, got {modes}")
        if sum(modes) == 0:
            _fail(f"{where}.modes", "at least one mode is needed")
        seg: dict[str, Any] = {
            "type": "continuum", "name": name, "length": length, "modes": modes,
            "origin": _vector(e, "origin", where, 6, default=[0.0] * 6),
            "prior_sigma": _vector(e, "prior_sigma", where, 3, default=list(DEFAULT_PRIOR_SIGMA), positive=True),
            "process_sigma": _vector(e, "process_sigma", where, 3, default=list(DEFAULT_PROCESS_SIGMA), positive=True),
        }
        if "axial_strain_sigma" in e:  # the segment's mean axial strain is estimated (datasets/README.md section 2)
            seg["axial_strain_sigma"] = _number(e, "axial_strain_sigma", where, positive=True)
            seg["axial_strain_process_sigma"] = _number(e, "axial_strain_process_sigma", where,
                                                        default=DEFAULT_AXIAL_STRAIN_PROCESS_SIGMA, positive=True)
        elif "axial_strain_process_sigma" in e:
            _fail(f"{where}.axial_strain_process_sigma", "needs axial_strain_sigma (the prior std of the strain)")
        stiff = e.get("stiffness", {})
        _check_keys(stiff, STIFFNESS_KEYS, f"{where}.stiffness")
        seg["stiffness"] = {k: _number(stiff, k, f"{where}.stiffness", positive=True) for k in stiff}
        if "rod" in e:  # the backbone rod's mass (the URDF's <inertial>): both keys, or neither
            rod = e["rod"]
            if not isinstance(rod, dict):
                _fail(f"{where}.rod", f"must be a mapping {{density: kg/m^3, area: m^2}}, got {_show(rod)}")
            _check_keys(rod, ROD_KEYS, f"{where}.rod")
            seg["rod"] = {k: _number(rod, k, f"{where}.rod", positive=True) for k in sorted(ROD_KEYS)}
        order = e.get("magnus_order", DEFAULT_MAGNUS_ORDER)
        if order not in (4, 6):
            _fail(f"{where}.magnus_order", f"must be 4 or 6, got {_show(order)}")
        seg["magnus_order"] = order
        for key, default in (("magnus_steps", DEFAULT_MAGNUS_STEPS), ("quadrature_order", DEFAULT_QUADRATURE_ORDER)):
            v = e.get(key, default)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                _fail(f"{where}.{key}", f"must be a positive integer, got {_show(v)}")
            seg[key] = v
        for kind_key, tendon in (("strings", False), ("tendons", True)):
            paths = e.get(kind_key, [])
            if not isinstance(paths, list):
                _fail(f"{where}.{kind_key}", "must be a list")
            seg[kind_key] = []
            for j, p in enumerate(paths):
                pw = f"{where}.{kind_key}[{j}]"
                vp = _validate_path(p, pw, length, tendon)
                claim(vp["name"], f"{pw}.name")
                seg[kind_key].append(vp)
        if "design" in e:
            seg["design"] = _validate_design(e["design"], f"{where}.design", length)
        elements.append(seg)
    out["chain"] = elements
    check_limits(out)
    if "prior" in d:
        out["prior"] = _validate_prior(d["prior"], elements)
    return out


PRIOR_KEYS = {"modes", "samples", "dropped", "seed", "envelope", "mc_error", "mean", "covariance", "discrepancy"}
DISCREPANCY_KEYS = {"tip", "strings", "backbone"}


PRIOR_BOUND = 1e6
"""Largest magnitude of any number of a ``prior:`` section (1/m, 1/m^2, m^2, rad^2)."""


def _matrix(v: Any, where: str, n: int) -> np.ndarray[Any, np.dtype[np.float64]]:
    if not isinstance(v, list) or len(v) != n or not all(
            isinstance(r, list) and len(r) == n and all(_finite(x) and abs(x) <= PRIOR_BOUND for x in r) for r in v):
        _fail(where, f"must be a {n} x {n} list of lists of finite numbers within +-{PRIOR_BOUND:g}")
    return np.array(v, dtype=float)


def _validate_prior(p: Any, elements: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``prior:`` section (``docs/prior.md``): the learnt Gaussian over every segment's
    coefficients (chain order), its basis (which must be the segments' ``modes``) and the model
    discrepancy; written by ``iscr-fusion prior``."""
    _check_keys(p, PRIOR_KEYS, "prior")
    segs = [e for e in elements if e["type"] == "continuum"]
    modes = p.get("modes")
    if not isinstance(modes, dict) or set(modes) != {e["name"] for e in segs}:
        _fail("prior.modes", "must map every segment's name to the basis the prior was learnt in")
    for e in segs:
        if modes[e["name"]] != e["modes"]:
            _fail(f"prior.modes.{e['name']}", f"the prior was learnt with modes {modes[e['name']]} but the segment "
                                              f"has {e['modes']}: run iscr-fusion prior again")
    n = sum(sum(e["modes"]) for e in segs)
    mean = p.get("mean")
    if not isinstance(mean, list) or len(mean) != n or not all(_finite(x) and abs(x) <= PRIOR_BOUND for x in mean):
        _fail("prior.mean", f"must be a list of {n} finite numbers (every segment's coefficients)")
    cov = _matrix(p.get("covariance"), "prior.covariance", n)
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12) or not np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() > 0:
        _fail("prior.covariance", "must be symmetric positive definite")
    disc = p.get("discrepancy", {})
    _check_keys(disc, DISCREPANCY_KEYS, "prior.discrepancy")
    tip = _matrix(disc.get("tip", np.zeros((6, 6)).tolist()), "prior.discrepancy.tip", 6)
    if not np.allclose(tip, tip.T, rtol=1e-6, atol=1e-15) or np.linalg.eigvalsh(0.5 * (tip + tip.T)).min() < -1e-15:
        _fail("prior.discrepancy.tip", "must be symmetric positive semi-definite")
    strings = disc.get("strings", {})
    known = {q["name"] for e in segs for q in e["strings"]}
    if not isinstance(strings, dict) or not all(k in known and _finite(v) and 0 <= v <= 1.0
                                                for k, v in strings.items()):
        _fail("prior.discrepancy.strings", "must map string names of the description to stds in [0, 1] m")
    backbone = disc.get("backbone", {})
    if not isinstance(backbone, dict) or not set(backbone) <= {e["name"] for e in segs}:
        _fail("prior.discrepancy.backbone", "must map segment names to lists of 3x3 covariances [m^2]")
    bb: dict[str, list[Any]] = {}
    for name, mats in backbone.items():
        where = f"prior.discrepancy.backbone.{name}"
        if not isinstance(mats, list) or len(mats) < 2:
            _fail(where, "must be a list of at least 2 3x3 covariances (evenly spaced from the base to the end)")
        ms = [_matrix(m, f"{where}[{i}]", 3) for i, m in enumerate(mats)]
        if any(np.linalg.eigvalsh(0.5 * (m + m.T)).min() < -1e-15 for m in ms):
            _fail(where, "every covariance must be positive semi-definite")
        bb[name] = [(0.5 * (m + m.T)).tolist() for m in ms]
    out = {k: p[k] for k in ("samples", "dropped", "seed", "envelope", "mc_error") if k in p}
    out.update({"modes": {k: list(v) for k, v in modes.items()}, "mean": [float(x) for x in mean],
                "covariance": (0.5 * (cov + cov.T)).tolist(),
                "discrepancy": {"tip": (0.5 * (tip + tip.T)).tolist(),
                                "strings": {k: float(v) for k, v in strings.items()}, "backbone": bb}})
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML file into a mapping, in the one dialect of :mod:`iscr_fusion.yamlio` (duplicate
    keys refused, aliases bounded); ``RobotDescriptionError`` if unreadable or not a mapping."""
    path = Path(path)
    d = load_text(read_text(path, "robot description", RobotDescriptionError), path, RobotDescriptionError)
    if not isinstance(d, dict):
        raise RobotDescriptionError(f"{path}: a robot description must be a YAML mapping")
    return d
