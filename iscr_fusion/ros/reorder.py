"""The node's reorder buffer: sensor messages of several topics merged in header-stamp order.

Each topic delivers its messages in stamp order (DDS keeps each writer's order), but the
strings and joints topics race each other.  A held message is released, smallest stamp first
(ties: strings before joints, then arrival), as soon as

* every other *live* kind has delivered a message at least as recent (its watermark, the
  largest stamp it delivered, is ``>=`` the message's stamp): nothing earlier can still come; or
* it has been held for ``window_s`` seconds (wall clock), for a kind that lags or stopped.

A kind is *live* while its last message arrived less than ``stale_s`` ago.  A kind that is
*awaited* (not yet seen since the first message of any kind, or since :meth:`expect`, e.g. a new
publisher matched its topic) counts as live for ``stale_s`` from then, and while it is awaited
the other kinds are held up to ``stale_s`` instead of ``window_s``: at start-up DDS discovery
may deliver one topic tens of milliseconds before the other, and the first messages still
merge in order.  A silent topic therefore delays the others by at most ``window_s`` (at
start-up by at most ``stale_s``), and only until it is stale.

The estimate of a strings message at ``t`` is :meth:`complete` once every live kind's
watermark is ``>= t`` and nothing stamped ``<= t`` is held: the EKF has then fused every message
stamped ``t``, as ``track`` does (:class:`~iscr_fusion.estimation.online.OnlineSession`).  A
message older than one already released is refused by the tracker and counted as late.

Pure Python; times are the caller's monotonic clock [s].
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

from ..conventions import REORDER_S
from ..estimation.types import KINDS, Measurement

STALE_S = 1.0
"""A kind silent this long [s] is no longer waited for."""
_RANK = {k: i for i, k in enumerate(KINDS)}


@dataclass(order=True)
class Held:
    """One buffered message: its sort key (stamp, kind rank, arrival number), arrival time [s]."""

    key: tuple[int, int, int]
    arrival: float = field(compare=False)
    measurement: Measurement = field(compare=False)


@dataclass
class _Kind:
    watermark: int | None = None
    last: float | None = None  # last arrival, or when it became awaited
    seen: bool = False


class ReorderBuffer:
    """Merge messages of the ``kinds`` (``strings``, ``joints``) by stamp; see the module docstring."""

    def __init__(self, kinds: list[str] | tuple[str, ...], window_s: float = REORDER_S,
                 stale_s: float = STALE_S) -> None:
        self.kinds = {k: _Kind() for k in kinds}
        self.window_s = float(window_s)
        self.stale_s = float(stale_s)
        self.heap: list[Held] = []
        self._count = 0
        self._started = False

    def __len__(self) -> int:
        return len(self.heap)

    def push(self, m: Measurement, arrival: float) -> None:
        """Hold message ``m`` that arrived at ``arrival`` [s]."""
        if not self._started:
            self._started = True
            for k in self.kinds.values():
                if k.last is None:
                    k.last = arrival  # unseen kinds are awaited for stale_s from now
        k = self.kinds.setdefault(m.kind, _Kind())
        k.last, k.seen = arrival, True
        k.watermark = m.t_ns if k.watermark is None else max(k.watermark, m.t_ns)
        self._count += 1
        heapq.heappush(self.heap, Held((m.t_ns, _RANK.get(m.kind, len(_RANK)), self._count), arrival, m))

    def expect(self, kind: str, now: float) -> None:
        """Await ``kind`` from ``now`` on (a publisher matched its topic: its first message may lag)."""
        k = self.kinds.setdefault(kind, _Kind())
        k.last, k.seen = now, False

    def restart(self, now: float) -> None:
        """Forget the watermarks (the stamps jumped back: a new recording); every kind is awaited."""
        for k in self.kinds.values():
            k.watermark, k.last, k.seen = None, now, False

    def _live(self, k: _Kind, now: float) -> bool:
        return k.last is not None and now - k.last < self.stale_s

    def awaiting(self, now: float, exclude: str | None = None) -> bool:
        """Whether a live kind (but ``exclude``) has not delivered its first message yet."""
        return any(not k.seen and self._live(k, now) for name, k in self.kinds.items() if name != exclude)

    def _covered(self, t_ns: int, now: float, exclude: str | None = None) -> bool:
        """Every live kind (but ``exclude``) has delivered a stamp ``>= t_ns``."""
        return all(k.watermark is not None and k.watermark >= t_ns
                   for name, k in self.kinds.items() if name != exclude and self._live(k, now))

    def timed_out(self, arrival: float, now: float, kind: str | None = None) -> bool:
        """Whether something that arrived at ``arrival`` has waited long enough for the others."""
        return now - arrival >= self.window_s and not self.awaiting(now, exclude=kind)

    def pop_ready(self, now: float, timeouts: bool = True) -> list[tuple[Measurement, float]]:
        """Release every message that may be fused now, in stamp order, with its arrival time;
        without ``timeouts`` only those the other topics cover (call it so before everything
        that already arrived has been pushed)."""
        out = []
        while self.heap:
            top = self.heap[0]
            m = top.measurement
            if not (self._covered(m.t_ns, now, exclude=m.kind) or
                    (timeouts and self.timed_out(top.arrival, now, m.kind))):
                break
            heapq.heappop(self.heap)
            out.append((m, top.arrival))
        return out

    def drain(self) -> list[tuple[Measurement, float]]:
        """Release everything held (at shutdown), in stamp order."""
        out = [(h.measurement, h.arrival) for h in sorted(self.heap)]
        self.heap.clear()
        return out

    def complete(self, t_ns: int, now: float) -> bool:
        """Whether every message stamped ``t_ns`` has been released (see the module docstring)."""
        return (not self.heap or self.heap[0].key[0] > t_ns) and self._covered(t_ns, now)

    def next_deadline(self, now: float, since: float | None = None) -> float | None:
        """The next time after ``now`` [s] at which a release (or the publication of an estimate
        pending ``since``) may become due without new input: a timeout, or a kind going stale."""
        first = [h for h in (self.heap[0].arrival if self.heap else None, since) if h is not None]
        if not first:
            return None
        times = [min(first) + self.window_s]
        times += [k.last + self.stale_s for k in self.kinds.values() if k.last is not None]
        future = [t for t in times if t > now]
        return min(future) if future else None
