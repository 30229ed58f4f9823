"""A recording streamed in one pass, in constant memory (``datasets/README.md`` section 3).

:class:`MeasurementStream` reads the sensor topics of a bag (the same :class:`~iscr_fusion.io.reader.BagQuery`,
checks and decoder as :func:`~iscr_fusion.io.reader.read_recording`) and passes its messages on
in stamp order within a window of :data:`REORDER_WINDOW` messages, applying the stamp policy
as they pass (:class:`~iscr_fusion.io.checks.StampPolicy`).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from ..estimation.types import Measurement
from ..kinematics.robot import Robot
from .checks import StampPolicy
from .reader import BagQuery, CustomStrings, open_reader, open_recording

REORDER_WINDOW = 4096
"""A streamed bag is put in stamp order within this many messages (a message later than that
behind its successors is passed on out of order; the tracker refuses it, and counts it)."""


class MeasurementStream:
    """The sensor messages of a bag as :class:`Measurement` s in stamp order, read in one pass.

    Use as a context manager (opening checks the bag and its topics' message types), then
    iterate once.  Memory does not grow with the recording: messages are put in stamp order
    within ``reorder`` messages (a heap, stable for equal stamps), and only counts are kept
    (``n_messages``, ``n_strings``, ``unknown_names``, and ``faults``: the stamp policy of
    :func:`~iscr_fusion.io.checks.audit_stamps` applied as the messages pass,
    :class:`~iscr_fusion.io.checks.StampPolicy`).  The truth topics are not read (whatever
    ``query.truth`` says); a bag with neither sensor topic is refused.
    """

    def __init__(self, path: str | Path, query: BagQuery, reorder: int = REORDER_WINDOW) -> None:
        self.path = Path(path)
        self.query = replace(query, truth=False, sensors=True, require_sensors=True)
        self.unknown_names: dict[str, int] = {}
        self.n_messages = 0
        self.n_strings = 0
        self.total = 0
        """Messages on the sensor topics (before the time window): a progress bar's total."""
        self.topics: dict[str, str] = {}
        self.stamps = StampPolicy()
        self.faults = self.stamps.counts
        """Stamp-policy counts (and, from the command, the reading faults): the summary's data faults."""
        self._reorder = max(1, int(reorder))
        self._stack: ExitStack | None = None
        self._items: Iterator[Measurement] | None = None

    def __enter__(self) -> MeasurementStream:
        self._stack = ExitStack()
        try:
            reader = self._stack.enter_context(open_reader(self.path, self.query.custom))
            src = open_recording(reader, self.path, self.query, self.unknown_names)
            self.topics = src.topics
            self.total = src.total
            self._items = (m for _, _, m in src.decoded() if isinstance(m, Measurement))
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._stack is not None:
            self._stack.close()

    def __iter__(self) -> Iterator[Measurement]:
        if self._items is None:
            raise RuntimeError("open the stream with `with` before iterating it")
        heap: list[tuple[int, int, bool, Measurement]] = []
        policy = self.stamps
        for seq, m in enumerate(self._items):
            backwards = policy.arrive(m)
            if backwards is None:
                continue
            heapq.heappush(heap, (m.t_ns, seq, backwards, m))
            if len(heap) > self._reorder:
                item = heapq.heappop(heap)
                if policy.emit(item[3], item[2]):
                    yield self._count(item[3])
        while heap:
            item = heapq.heappop(heap)
            if policy.emit(item[3], item[2]):
                yield self._count(item[3])

    def _count(self, m: Measurement) -> Measurement:
        self.n_messages += 1
        self.n_strings += m.kind == "strings"
        return m


def stream_for_robot(path: str | Path, robot: Robot, start_s: float | None = None, end_s: float | None = None,
                     custom: CustomStrings | None = None) -> MeasurementStream:
    """A :class:`MeasurementStream` with the robot's topics and names (open it with ``with``)."""
    return MeasurementStream(path, BagQuery.for_robot(robot, start_s, end_s, custom, truth=False))
