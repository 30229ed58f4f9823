"""The mcap files written carry every chunk's CRC-32: a flipped bit is refused by the readers
that validate CRCs (the ``mcap`` package, rosbags), where rosbags' own writer wrote 0 ("none")."""
from __future__ import annotations

import numpy as np
import pytest

from iscr_fusion.errors import BagError
from iscr_fusion.io.writer import BagWriter


def _write(path, n=3000):
    with BagWriter(path, "mcap") as w:
        for i in range(n):  # a few chunks of 1 MiB
            t = 1_000_000_000 + i * 1_000_000
            w.write("/iscr/strings", w.joint_state(t, [f"seg{k}/string{k}" for k in range(40)], np.full(40, 0.001 * i)), t)


def test_chunks_carry_their_crc_and_a_flipped_bit_is_refused(tmp_path):
    from mcap.reader import make_reader
    bag = tmp_path / "b"
    _write(bag)
    f = next(bag.glob("*.mcap"))
    with open(f, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert sum(1 for _ in reader.iter_messages()) == 3000
    with open(f, "rb") as fh:  # every chunk's uncompressed_crc is set (rosbags writes 0)
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader
        crcs = [r.uncompressed_crc for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(crcs) >= 2 and all(crcs)
    data = bytearray(f.read_bytes())
    data[len(data) // 3] ^= 0x01
    f.write_bytes(bytes(data))
    from mcap.stream_reader import CRCValidationError
    with open(f, "rb") as fh, pytest.raises(CRCValidationError, match="crc validation failed in Chunk"):
        sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages())
    from iscr_fusion.io.reader import messages, open_reader
    with pytest.raises(BagError, match=r"cannot read bag \(ReaderError: Chunk checksum mismatch"), open_reader(bag) as r:
        sum(1 for _ in messages(bag, r, list(r.connections)))
