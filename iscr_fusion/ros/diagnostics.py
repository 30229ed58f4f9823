"""The node's health on ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``).

One ``DiagnosticStatus`` named :data:`STATUS_NAME` (``hardware_id`` the robot's name) with
these values (``KeyValue``, numbers as text):

* ``nis_per_dof`` (every update since the start) and ``nis_band_lo`` / ``nis_band_hi``, its 95%
  chi-square band ``chi2.ppf([0.025, 0.975], total_dof) / total_dof``; ``nis_per_dof_recent``
  with its band over the last :data:`RECENT` updates;
* ``messages``, ``estimates``, ``updates``, ``rejected``, ``skipped`` (NaN/inf readings),
  ``unknown`` (names not in the description), ``late`` (older than a fused message: refused),
  ``malformed`` (unreadable messages), ``errors`` (updates that failed; the tracker restarts),
  ``restarts`` (the stamps jumped back by more than a second, e.g. a new replay: the tracker restarts),
  ``implausible_stamp`` and ``clock_jumps`` (the session's clock,
  :class:`~iscr_fusion.estimation.clock.StampClock`: a message stamped more than 1 s ahead of it
  or 10 s behind is dropped; the first message waits for a second that agrees);
* ``update_rate_hz`` (estimates per second since the last report), ``cpu_s`` (the process's CPU
  time since its start, DDS threads included), ``latency_median_ms``,
  ``latency_p99_ms``, ``latency_max_ms`` (from a strings message's arrival to the publication of
  its estimate: tip, backbone, state and ``/tf``; over the last :data:`RECENT` estimates), the same
  as ``markers_latency_*`` to the publication of its markers (published after the estimate),
  ``held`` (messages in the reorder buffer);
* ``wrong_type_publishers``: publishers of another type on a sensor topic (their messages never
  arrive);
* ``same_name_nodes``: other nodes in the graph with this node's name and namespace (both
  publish the same topics);
* ``isolated`` (readings left out because their sensor was isolated) and ``isolated_sensors``: the
  sensors isolated now, by name with the reason (``seg1/s1 (stuck); ...``;
  :mod:`~iscr_fusion.estimation.faults`);
* with a fixed-lag smoother (``lag``): ``smoothed`` (its estimates), ``lag_window_s`` (its window
  now), ``lag_shortened`` (how often it was halved as it could not keep up, and the last reason),
  ``smoothed_latency_median_ms`` / ``_p99_ms`` / ``_max_ms`` (from the arrival of the newest
  message received, the one after which an estimate left the window or a later one, to its
  publication) and ``smoothed_behind_median_s`` /
  ``_max_s`` (the newest fused stamp minus the published smoothed stamp).

The level is ERROR with a wrong-type publisher, WARN when another node has this node's name,
the recent NIS is outside its band, messages were late or malformed since the last report, a
sensor is isolated or the smoother's window was shortened since the last report, else OK.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from scipy.stats import chi2

from ..estimation.health import nis_advice
from .messages import header

STATUS_NAME = "iscr_fusion: estimator"
RECENT = 200
"""Updates (NIS) and estimates (latency) in the recent statistics."""
OK, WARN, ERROR = 0, 1, 2
"""``DiagnosticStatus`` levels (the message stores them as one byte)."""
COUNTS = ("messages", "estimates", "updates", "rejected", "skipped", "unknown", "late", "malformed", "errors",
          "restarts", "implausible_stamp", "clock_jumps", "isolated")


def nis_band(total_dof: int) -> tuple[float, float]:
    """95% band of the mean NIS per dof of chi-square samples with ``total_dof`` dof in all."""
    lo, hi = np.asarray(chi2.ppf([0.025, 0.975], total_dof), dtype=float) / total_dof
    return float(lo), float(hi)


@dataclass
class Health:
    """Counters and recent statistics of the node (see the module docstring)."""

    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTS, 0))
    nis_sum: float = 0.0
    dof_sum: int = 0
    recent_nis: deque[tuple[float, int]] = field(default_factory=lambda: deque(maxlen=RECENT))
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    marker_latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    wrong_types: dict[tuple[str, str], str] = field(default_factory=dict)
    same_name: int = 0
    smoothed_latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    smoothed_behind_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    lag_window_s: float | None = None
    """The fixed-lag smoother's window now (None without one)."""
    lag_changes: list[str] = field(default_factory=list)
    _reported_changes: int = 0
    isolated: dict[str, str] = field(default_factory=dict)
    """Sensors isolated now: name -> reason (the tracker's fault monitor)."""
    _last_report: tuple[float, int, int, int] | None = None  # (time, estimates, late, malformed)

    def add_nis(self, nis: float, dof: int) -> None:
        """One update's NIS and its degrees of freedom."""
        self.nis_sum += nis
        self.dof_sum += dof
        self.recent_nis.append((nis, dof))

    def nis(self) -> tuple[float, float, float] | None:
        """NIS per dof since the start and its band, or None before the first update."""
        if not self.dof_sum:
            return None
        return (self.nis_sum / self.dof_sum, *nis_band(self.dof_sum))

    def recent(self) -> tuple[float, float, float] | None:
        """NIS per dof over the recent updates and its band."""
        dof = sum(d for _, d in self.recent_nis)
        if not dof:
            return None
        return (sum(n for n, _ in self.recent_nis) / dof, *nis_band(dof))

    def values(self, now: float, held: int) -> tuple[int, str, list[tuple[str, str]]]:
        """(level, message, key-values) of a report at ``now`` [s, monotonic]."""
        c = self.counts
        last = self._last_report or (now, c["estimates"], c["late"], c["malformed"])
        dt = now - last[0]
        rate = (c["estimates"] - last[1]) / dt if dt > 0 else 0.0
        self._last_report = (now, c["estimates"], c["late"], c["malformed"])
        kv: list[tuple[str, str]] = [(k, str(c[k])) for k in COUNTS]
        level, problems = OK, []
        total, recent = self.nis(), self.recent()
        if total is not None:
            kv += [("nis_per_dof", f"{total[0]:.6f}"), ("nis_band_lo", f"{total[1]:.6f}"),
                   ("nis_band_hi", f"{total[2]:.6f}"), ("nis_dof", str(self.dof_sum))]
        if recent is not None:
            kv += [("nis_per_dof_recent", f"{recent[0]:.6f}"), ("nis_band_recent_lo", f"{recent[1]:.6f}"),
                   ("nis_band_recent_hi", f"{recent[2]:.6f}")]
            if not recent[1] <= recent[0] <= recent[2]:
                level = WARN
                problems.append(f"NIS per dof {recent[0]:.2f} outside {recent[1]:.2f}..{recent[2]:.2f}: "
                                f"{nis_advice(*recent)}")
        kv += [("update_rate_hz", f"{rate:.2f}"), ("cpu_s", f"{time.process_time():.3f}")]
        for name, lat in (("latency", self.latency_s), ("markers_latency", self.marker_latency_s)):
            if lat:
                ms = 1e3 * np.array(lat)
                kv += [(f"{name}_median_ms", f"{np.median(ms):.3f}"),
                       (f"{name}_p99_ms", f"{np.percentile(ms, 99):.3f}"), (f"{name}_max_ms", f"{ms.max():.3f}")]
        kv.append(("held", str(held)))
        if self.lag_window_s is not None:
            kv += [("smoothed", str(c.get("smoothed", 0))), ("lag_window_s", f"{self.lag_window_s:g}"),
                   ("lag_shortened", f"{len(self.lag_changes)}" + (f" (last: {self.lag_changes[-1]})"
                                                                    if self.lag_changes else ""))]
            if self.smoothed_latency_s:
                ms = 1e3 * np.array(self.smoothed_latency_s)
                kv += [("smoothed_latency_median_ms", f"{np.median(ms):.3f}"),
                       ("smoothed_latency_p99_ms", f"{np.percentile(ms, 99):.3f}"),
                       ("smoothed_latency_max_ms", f"{ms.max():.3f}")]
            if self.smoothed_behind_s:
                kv += [("smoothed_behind_median_s", f"{np.median(self.smoothed_behind_s):.4f}"),
                       ("smoothed_behind_max_s", f"{max(self.smoothed_behind_s):.4f}")]
            if len(self.lag_changes) > self._reported_changes:
                level = max(level, WARN)
                problems.append(self.lag_changes[-1])
                self._reported_changes = len(self.lag_changes)
        for what, i in (("late", 2), ("malformed", 3)):
            if c[what] > last[i]:
                level = max(level, WARN)
                problems.append(f"{c[what] - last[i]} {what} message(s)")
        kv.append(("wrong_type_publishers", "; ".join(f"{t} on {topic} ({node})"
                                                      for (topic, t), node in self.wrong_types.items())))
        kv.append(("same_name_nodes", str(self.same_name)))
        if self.same_name:
            level = max(level, WARN)
            problems.append(f"{self.same_name} other node(s) of this name")
        kv.append(("isolated_sensors", "; ".join(f"{n} ({why})" for n, why in sorted(self.isolated.items()))))
        if self.isolated:
            level = max(level, WARN)
            problems.append("isolated: " + ", ".join(sorted(self.isolated)))
        if self.wrong_types:
            level = ERROR
            problems.append("publisher(s) of a wrong message type on a sensor topic")
        msg = "; ".join(problems) if problems else f"{c['estimates']} estimates, NIS consistent"
        return level, msg, kv

    def array(self, t_ns: int, now: float, robot_name: str, held: int) -> DiagnosticArray:
        """The ``DiagnosticArray`` of a report stamped ``t_ns`` (the node's clock)."""
        level, msg, kv = self.values(now, held)
        st = DiagnosticStatus(level=bytes([level]), name=STATUS_NAME, message=msg, hardware_id=robot_name,
                              values=[KeyValue(key=k, value=v) for k, v in kv])
        return DiagnosticArray(header=header(t_ns, ""), status=[st])
