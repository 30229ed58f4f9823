"""Scenario files: load and motion profiles for the simulator (``datasets/scenarios/*.yaml``).

A scenario maps channels to lists of profiles that are summed::

    name: tip_load
    duration: 20.0                      # s, default for --duration
    joints:   {j1: [{type: sine, amplitude: 0.3, period: 12}]}          # rad
    tendons:  {"*/t1": [{type: sine, mean: 2.0, amplitude: 2.0, period: 8}]}   # N (clipped at 0)
    tip_force:  [{type: pulse, start: 5, end: 12, ramp: 1.5, value: [0, 0.3, 0]}]  # N, base frame
    tip_moment: []                                                       # N m, base frame

Channel keys are exact names or shell-style patterns (``fnmatch``) matched against the
description's joint and tendon names; a key that matches nothing is ignored with a warning
(so one scenario serves robots with and without base joints).  Profile types:

* ``constant``: ``value``.
* ``sine``: ``mean + amplitude sin(2 pi t / period + phase)`` (``phase_deg``).
* ``pulse``: 0 before ``start``, a raised-cosine ramp of ``ramp`` s up to ``value``, held, and down
  again ending at ``end`` (a load that comes and goes).
* ``pushes``: raised-cosine bumps of ``duration`` s and peak ``value`` starting at each of ``times``
  (contact-like pushes).

Vector channels (tip force and moment) take 3-vectors for ``value``, ``mean`` and ``amplitude``.

``speedup: {at: 10.0, factor: 10.0}`` (optional) plays the whole motion ``factor`` times faster
from ``at`` seconds on (every profile, and a modal truth's own trajectories, run on the warped
time ``tau(t) = t`` before ``at`` and ``at + factor (t - at)`` after): a recording whose pace
changes, for the adaptive tracker.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import Array
from ..errors import ScenarioError
from ..safeio import read_text
from ..yamlio import cut, load_text, show

PROFILE_KEYS = {
    "constant": {"type", "value"},
    "sine": {"type", "mean", "amplitude", "period", "phase_deg"},
    "pulse": {"type", "start", "end", "ramp", "value"},
    "pushes": {"type", "times", "duration", "value"},
}
TOP_KEYS = {"name", "description", "duration", "joints", "tendons", "tip_force", "tip_moment", "speedup"}
SPEEDUP_KEYS = {"at", "factor"}
MAX_VALUE = 1e6
"""Largest magnitude of any number of a profile (rad, N, N m, s)."""
MAX_DURATION_S = 86400.0
"""Largest scenario ``duration`` [s]."""
MAX_CHANNELS = 1024
"""Channel keys per kind (joints, tendons)."""
MAX_PROFILES = 256
"""Profiles per channel (and per tip force or moment)."""
MAX_PUSHES = 10000
"""Entries of a ``pushes`` profile's ``times``."""


def _smoothstep(x: Array) -> Array:
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _vec(v: Any, dim: int, where: str) -> Array:
    ok = (isinstance(v, (int, float)) and _number(v) is not None) or \
        (isinstance(v, (list, tuple)) and len(v) == 3 and all(_number(x) is not None for x in v))
    a = np.asarray(v, dtype=float) if ok and not isinstance(v, bool) else None
    shape_ok = a is not None and (a.shape in ((3,), ()) if dim == 3 else a.shape == ())
    if a is None or not shape_ok or not np.all(np.abs(a) <= MAX_VALUE):
        kind = "a number" if dim == 1 else "a number or a list of 3 numbers"
        raise ScenarioError(f"{where}: must be {kind} within +-{MAX_VALUE:g}, got {_show(v)}")
    return a


def _show(v: Any) -> str:
    """A bounded ``repr`` (:func:`iscr_fusion.yamlio.show`)."""
    return show(v)


def _number(v: Any) -> float | None:
    """A finite YAML number within +-:data:`MAX_VALUE`, else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if abs(f) <= MAX_VALUE else None


def evaluate_profile(p: dict[str, Any], t: Array, dim: int, where: str) -> Array:
    """Values of one profile at times ``t`` [s]: shape (len(t),) or (len(t), 3)."""
    if not isinstance(p, dict) or not isinstance(p.get("type"), str) or p["type"] not in PROFILE_KEYS:
        raise ScenarioError(f"{where}.type: must be one of {', '.join(PROFILE_KEYS)}")
    kind = p["type"]
    for k in p:
        if k not in PROFILE_KEYS[kind]:
            raise ScenarioError(f"{where}.{cut(str(k), 60)}: unknown key for a {kind} profile")

    def num(key: str, default: Any = ...) -> float:
        if key not in p:
            if default is ...:
                raise ScenarioError(f"{where}.{key}: missing")
            return float(default)
        v = _number(p[key])
        if v is None:
            raise ScenarioError(f"{where}.{key}: must be a number within +-{MAX_VALUE:g}, got {_show(p[key])}")
        return v

    def val(key: str, default: Any = ...) -> Array:
        if key not in p:
            if default is ...:
                raise ScenarioError(f"{where}.{key}: missing")
            return np.asarray(default, dtype=float)
        return _vec(p[key], dim, f"{where}.{key}")

    shape = (len(t), 3) if dim == 3 else (len(t),)
    if kind == "constant":
        out = np.broadcast_to(val("value"), shape).copy()
    elif kind == "sine":
        period = num("period")
        if period <= 0:
            raise ScenarioError(f"{where}.period: must be > 0")
        w = np.sin(2 * np.pi * t / period + np.deg2rad(num("phase_deg", 0.0)))
        out = np.broadcast_to(val("mean", 0.0), shape) + (w[:, None] if dim == 3 else w) * val("amplitude")
    elif kind == "pulse":
        start, end, ramp = num("start"), num("end"), num("ramp", 1.0)
        if end <= start or ramp < 0 or 2 * ramp > end - start:
            raise ScenarioError(f"{where}: a pulse needs start < end and 0 <= ramp <= (end - start) / 2")
        r = max(ramp, 1e-9)
        env = _smoothstep((t - start) / r) * _smoothstep((end - t) / r)
        out = (env[:, None] if dim == 3 else env) * val("value")
    else:
        times = p.get("times")
        if not isinstance(times, list) or not times or len(times) > MAX_PUSHES or \
                not all(_number(x) is not None for x in times):
            raise ScenarioError(f"{where}.times: must be a non-empty list of at most {MAX_PUSHES} start times [s]")
        dur = num("duration")
        if dur <= 0:
            raise ScenarioError(f"{where}.duration: must be > 0")
        env = np.zeros(len(t))
        for t0 in times:
            x = (t - float(t0)) / dur
            env += np.where((x >= 0) & (x <= 1), np.sin(np.pi * np.clip(x, 0, 1)) ** 2, 0.0)
        out = (env[:, None] if dim == 3 else env) * val("value")
    return out


@dataclass
class Scenario:
    """A validated scenario (see the module docstring)."""

    name: str
    description: str = ""
    duration: float | None = None
    joints: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    tendons: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    tip_force: list[dict[str, Any]] = field(default_factory=list)
    tip_moment: list[dict[str, Any]] = field(default_factory=list)
    source: str = "<dict>"
    warnings: list[str] = field(default_factory=list)
    speedup: tuple[float, float] | None = None

    @classmethod
    def from_dict(cls, d: Any, source: str = "<dict>") -> Scenario:
        """Validate a mapping (``ScenarioError`` naming the field)."""
        if not isinstance(d, dict):
            raise ScenarioError(f"{source}: a scenario must be a YAML mapping")
        for k in d:
            if k not in TOP_KEYS:
                raise ScenarioError(f"{source}: {cut(str(k), 60)}: unknown key "
                                    f"(allowed: {', '.join(sorted(TOP_KEYS))})")
        dur = d.get("duration")
        if dur is not None and not (_number(dur) is not None and 0 < dur <= MAX_DURATION_S):
            raise ScenarioError(f"{source}: duration: must be a number of seconds in (0, {MAX_DURATION_S:g}]")
        for key in ("joints", "tendons"):
            chans = d.get(key, {})
            if not isinstance(chans, dict) or len(chans) > MAX_CHANNELS:
                raise ScenarioError(f"{source}: {key}: must be a mapping name -> list of profiles "
                                    f"(at most {MAX_CHANNELS} names)")
            for k, v in chans.items():
                if not isinstance(k, str) or not k.isprintable() or len(k) > 256:
                    raise ScenarioError(f"{source}: {key}: {_show(k)}: a channel key must be a name or a pattern")
                if isinstance(v, list) and len(v) > MAX_PROFILES:
                    raise ScenarioError(f"{source}: {key}.{k}: more than {MAX_PROFILES} profiles")
        for key in ("tip_force", "tip_moment"):
            if not isinstance(d.get(key, []), list) or len(d.get(key, [])) > MAX_PROFILES:
                raise ScenarioError(f"{source}: {key}: must be a list of at most {MAX_PROFILES} profiles")
        name = d.get("name", Path(source).stem)
        if not isinstance(name, str) or not name.isprintable() or len(name) > 256:
            raise ScenarioError(f"{source}: name: must be a printable string of at most 256 characters")
        sc = cls(name, str(d.get("description", "")),
                 float(dur) if dur is not None else None,
                 {k: _as_list(v) for k, v in d.get("joints", {}).items()},
                 {k: _as_list(v) for k, v in d.get("tendons", {}).items()},
                 d.get("tip_force", []), d.get("tip_moment", []), source, speedup=_speedup(d.get("speedup"), source))
        t = np.linspace(0, 1, 3)
        for key, chans, dim in (("joints", sc.joints, 1), ("tendons", sc.tendons, 1)):
            for name, profs in chans.items():
                for i, p in enumerate(profs):
                    evaluate_profile(p, t, dim, f"{source}: {key}.{name}[{i}]")
        for key, profs in (("tip_force", sc.tip_force), ("tip_moment", sc.tip_moment)):
            for i, p in enumerate(profs):
                evaluate_profile(p, t, 3, f"{source}: {key}[{i}]")
        return sc

    @classmethod
    def from_yaml(cls, path: str | Path) -> Scenario:
        """Load and validate a scenario file."""
        path = Path(path)
        return cls.from_dict(load_text(read_text(path, "scenario", ScenarioError), path, ScenarioError), str(path))

    def _channel(self, chans: dict[str, list[dict[str, Any]]], names: list[str], t: Array, key: str) -> Array:
        out = np.zeros((len(t), len(names)))
        for pattern, profs in chans.items():
            hit = [i for i, n in enumerate(names) if fnmatch(n, pattern)]
            if not hit:
                msg = (f"scenario {self.name}: {key}.{pattern} matches no {key[:-1]} of the robot "
                       f"({', '.join(names) or 'none'}); ignored")
                if msg not in self.warnings:
                    self.warnings.append(msg)
                continue
            total = sum((evaluate_profile(p, t, 1, f"{key}.{pattern}") for p in profs), np.zeros(len(t)))
            out[:, hit] += total[:, None]
        return out

    def warp(self, t: Array) -> Array:
        """The scenario time ``tau(t)`` at which the motion is played (``speedup``; else ``t``)."""
        t = np.asarray(t, dtype=float)
        if self.speedup is None:
            return t
        at, factor = self.speedup
        out: Array = np.where(t < at, t, at + factor * (t - at))
        return out

    def joints_at(self, names: list[str], t: Array) -> Array:
        """Joint angles (len(t), len(names)) [rad]."""
        return self._channel(self.joints, names, t, "joints")

    def tensions_at(self, names: list[str], t: Array) -> Array:
        """Tendon tensions (len(t), len(names)) [N], clipped at 0 (a tendon cannot push)."""
        return np.maximum(self._channel(self.tendons, names, t, "tendons"), 0.0)

    def force_at(self, t: Array) -> Array:
        """External tip force (len(t), 3) [N], base frame."""
        return sum((evaluate_profile(p, t, 3, "tip_force") for p in self.tip_force), np.zeros((len(t), 3)))

    def moment_at(self, t: Array) -> Array:
        """External tip moment (len(t), 3) [N m], base frame."""
        return sum((evaluate_profile(p, t, 3, "tip_moment") for p in self.tip_moment), np.zeros((len(t), 3)))


def _speedup(v: Any, source: str) -> tuple[float, float] | None:
    if v is None:
        return None
    if not isinstance(v, dict) or set(v) != SPEEDUP_KEYS or not all(
            isinstance(v[k], (int, float)) and not isinstance(v[k], bool) and np.isfinite(v[k]) for k in SPEEDUP_KEYS):
        raise ScenarioError(f"{source}: speedup: must be {{at: S, factor: F}} with numbers")
    if v["at"] < 0 or v["factor"] <= 0:
        raise ScenarioError(f"{source}: speedup: needs at >= 0 and factor > 0")
    return float(v["at"]), float(v["factor"])


def _as_list(v: Any) -> list[dict[str, Any]]:
    return v if isinstance(v, list) else [v]
