"""The clock of a live session: which message stamps are plausible, so that no single message
can blank or stall a session.

A live transport (``track --udp``, a journal replayed) knows two clocks: the stamps the sender
writes and its own monotonic clock of arrival times.  :class:`StampClock` follows the sender's
clock from the stamps it has accepted: after accepting a message stamped ``t_ref`` that arrived
at ``a_ref``, the session's clock at arrival time ``a`` reads

.. math:: c(a) = t_\\mathrm{ref} + \\max(0, a - a_\\mathrm{ref})

and a message stamped ``t`` arriving at ``a`` is *plausible* when

.. math:: c(a) - B_\\mathrm{past} \\le t \\le c(a) + B_\\mathrm{future}

(:data:`FUTURE_BOUND_NS`, :data:`PAST_BOUND_NS`).  Plausible messages are passed on and move
``t_ref`` forward; the others are dropped and counted ``implausible_stamp``.  A replay sent
faster than real time stays plausible (each stamp is close to the previous one), and so does a
sender that resumes after an outage (the arrival clock ran on meanwhile).

* *Start.* The first message is believed only once another one agrees with it (is plausible
  with the first as reference): until then the messages are held (at most :data:`HOLD`, the
  oldest dropped and counted), then the agreeing one becomes the reference and every held
  message plausible against it is passed on in arrival order.  So a first packet stamped
  2^31 - 1 s changes nothing: it is held, disagrees with every real one and is dropped.
* *A clock that really jumped* (a sender restarted with another clock, a replay paused and
  resumed): :data:`REANCHOR` implausible messages in a row, each plausible against the one
  before it, move the reference to the last of them (counted ``clock_jumps``): the first
  ``REANCHOR - 1`` are dropped, the session goes on.  One message can never do it.

The rule depends only on the messages and their arrival times, so a journal replayed with the
recorded arrival times gives the live session's decisions exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

FUTURE_BOUND_NS = 1_000_000_000
"""A stamp further than this ahead of the session's clock is implausible [ns] (1 s)."""
PAST_BOUND_NS = 10_000_000_000
"""A stamp further than this behind the session's clock is implausible [ns] (10 s)."""
HOLD = 8
"""Messages held at most at the start, before two agree."""
REANCHOR = 3
"""Implausible messages in a row, agreeing with each other, that move the session's clock."""

T = TypeVar("T")


def plausible(t_ns: int, arrival_ns: int, ref_t_ns: int, ref_arrival_ns: int) -> bool:
    """Whether a stamp ``t_ns`` arriving at ``arrival_ns`` is plausible against the reference
    ``(ref_t_ns, ref_arrival_ns)`` (module docstring)."""
    now = ref_t_ns + max(0, arrival_ns - ref_arrival_ns)
    return now - PAST_BOUND_NS <= t_ns <= now + FUTURE_BOUND_NS


class StampClock(Generic[T]):
    """The stamp plausibility rule of a live session (module docstring).

    ``stamp(item)`` gives an item's stamp [ns].  :meth:`offer` takes each item with its arrival
    time [ns, any monotonic clock] and returns the items passed on (none, or several when the
    start is confirmed); :meth:`finish` drops what is still held.  :attr:`counts` holds
    ``implausible_stamp`` and ``clock_jumps``.
    """

    def __init__(self, stamp: Callable[[T], int]) -> None:
        self.stamp = stamp
        self.counts = {"implausible_stamp": 0, "clock_jumps": 0}
        self._ref: tuple[int, int] | None = None
        self._held: list[tuple[T, int]] = []  # before the start is confirmed
        self._outliers: list[tuple[int, int]] = []  # implausible in a row: (stamp, arrival)

    @property
    def reference(self) -> tuple[int, int] | None:
        """``(t_ref, a_ref)`` [ns], or None before the start is confirmed."""
        return self._ref

    def offer(self, item: T, arrival_ns: int) -> list[T]:
        """The items passed on after ``item`` arrived at ``arrival_ns``."""
        t = self.stamp(item)
        if self._ref is None:
            return self._start(item, t, arrival_ns)
        if plausible(t, arrival_ns, *self._ref):
            self._outliers.clear()
            self._advance(t, arrival_ns)
            return [item]
        self.counts["implausible_stamp"] += 1
        out = self._outliers
        if out and not plausible(t, arrival_ns, *out[-1]):
            out.clear()
        out.append((t, arrival_ns))
        if len(out) >= REANCHOR:  # the clock jumped: this one is passed on, those before it stay dropped
            self.counts["implausible_stamp"] -= 1
            self.counts["clock_jumps"] += 1
            out.clear()
            self._ref = (t, arrival_ns)
            return [item]
        return []

    def _advance(self, t: int, arrival_ns: int) -> None:
        assert self._ref is not None
        if t > self._ref[0]:
            self._ref = (t, arrival_ns)

    def _start(self, item: T, t: int, arrival_ns: int) -> list[T]:
        for i, (h, a) in enumerate(self._held):
            if plausible(t, arrival_ns, self.stamp(h), a):
                self._ref = (self.stamp(h), a)
                passed = [h]
                for h2, a2 in [*self._held[i + 1:], (item, arrival_ns)]:
                    if plausible(self.stamp(h2), a2, *self._ref):
                        self._advance(self.stamp(h2), a2)
                        passed.append(h2)
                    else:
                        self.counts["implausible_stamp"] += 1
                self.counts["implausible_stamp"] += i  # held before the agreeing one: none agreed with them
                self._held.clear()
                return passed
        self._held.append((item, arrival_ns))
        if len(self._held) > HOLD:
            self._held.pop(0)
            self.counts["implausible_stamp"] += 1
        return []

    def finish(self) -> int:
        """Drop what is still held (no second message agreed with it; counted); the number dropped."""
        n = len(self._held)
        self.counts["implausible_stamp"] += n
        self._held.clear()
        self._outliers.clear()
        return n
