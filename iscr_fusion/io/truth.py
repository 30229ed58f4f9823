"""The truth topics of a simulated recording, copied into an estimate bag (``track/smooth --with-truth``).

With them in one bag, the lab's tools compare estimate and truth without a conversion:
``evo_ape bag2 EST /iscr/truth/tip /iscr/estimate/tip`` (``evo_ape bag`` for a ROS 1 ``.bag``),
Foxglove or RViz showing both.  The messages are decoded and encoded again (:mod:`iscr_fusion.io.wire`),
so a recording in one storage gives truth topics in the estimate bag's own (ROS 1 headers
numbered per topic), written at their header stamps.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

from .._typing import Array
from ..conventions import SIMULATED_LATENCY_NS, TRUTH_BACKBONE, TRUTH_STATE, TRUTH_TIP
from ..errors import BagError
from . import wire
from .checks import TRUTH_TYPES, check_topic_types
from .reader import messages, open_reader


@dataclass(frozen=True)
class TruthMessage:
    """One truth message: its header stamp [ns] (the receive time where that is zero), topic, and
    payload: a 4x4 pose (tip), (N, 4, 4) frames (backbone) or ``(labels_sizes, data)`` (state)."""

    t_ns: int
    topic: str
    payload: Array | tuple[list[tuple[str, int]], Array]


def truth_messages(path: Path) -> Generator[TruthMessage, None, None]:
    """The truth messages of the recording ``path``, in the order it holds them.

    Raises
    ------
    BagError
        when the recording has no ``/iscr/truth/tip`` (not a simulated bag), or is damaged.
    """
    with open_reader(path) as reader:
        check_topic_types(path, reader.connections, TRUTH_TYPES)
        conns = [c for c in reader.connections if c.topic in TRUTH_TYPES]
        if not any(c.topic == TRUTH_TIP for c in conns):
            raise BagError(f"{path}: no {TRUTH_TIP} topic to copy (--with-truth needs a simulated recording)")
        ros1 = not reader.is2
        try:
            for conn, t_bag, raw in messages(path, reader, conns):
                if conn.topic == TRUTH_STATE:  # no header: at the stamp of its strings message
                    dims, d = wire.decode_float64_array(raw, ros1)
                    yield TruthMessage(int(t_bag) - SIMULATED_LATENCY_NS, TRUTH_STATE, (dims, d))
                elif conn.topic == TRUTH_TIP:
                    t, T = wire.decode_pose_stamped(raw, ros1)
                    yield TruthMessage(t or int(t_bag), TRUTH_TIP, T)
                elif conn.topic == TRUTH_BACKBONE:
                    t, F = wire.decode_pose_array(raw, ros1)
                    yield TruthMessage(t or int(t_bag), TRUTH_BACKBONE, F)
        except wire.WireError as exc:
            raise BagError(f"{path}: a truth message cannot be read ({exc})") from None


def encode_truth(m: TruthMessage, frame_id: str, ros1: bool, seq: int) -> tuple[str, bytes]:
    """The message type and bytes of ``m`` in the output's serialisation (header ``frame_id``, ROS 1
    header ``seq``)."""
    if m.topic == TRUTH_STATE:
        assert isinstance(m.payload, tuple)
        dims, d = m.payload
        return wire.FLOAT64_ARRAY, wire.encode_float64_array(dims, d, ros1)
    assert not isinstance(m.payload, tuple)
    rows = wire.matrices_to_poses(m.payload.reshape(-1, 4, 4))
    if m.topic == TRUTH_TIP:
        return wire.POSE_STAMPED, wire.encode_pose_stamped(m.t_ns, frame_id, rows[0], ros1, seq)
    return wire.POSE_ARRAY, wire.encode_pose_array(m.t_ns, frame_id, rows, ros1, seq)
