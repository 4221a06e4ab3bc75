"""The state message's wire format and the neighbour freshness buffer."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from swarm_mav.agent.message import (
    FLAG_AIRBORNE,
    FLAG_READY,
    STATE_VERSION,
    MessageError,
    StateMessage,
    decode,
    encode,
    mission_hash,
)
from swarm_mav.agent.neighbours import NeighbourBuffer

H = mission_hash("name: m\n")


def _msg(sysid: int = 3, seq: int = 7, t: float = 1.25, n: int = 2) -> StateMessage:
    rng = np.random.default_rng(seq)
    return StateMessage(sysid, seq, t, rng.normal(size=3), rng.normal(size=n), rng.normal(size=n),
                        FLAG_AIRBORNE | FLAG_READY, H)


@pytest.mark.parametrize("n", [2, 3])
def test_round_trip_is_bit_for_bit_and_compact(n: int) -> None:
    m = _msg(n=n)
    data = encode(m)
    assert len(data) == 44 + 16 * n and data[0] == STATE_VERSION
    got = decode(data, mission=H)
    assert (got.sysid, got.seq, got.t_s, got.flags, got.mission) == (m.sysid, m.seq, m.t_s, m.flags, H)
    for f in ("p", "phi", "vd_hat"):
        assert getattr(got, f).tobytes() == getattr(m, f).tobytes()
    # the layout is the documented one: little-endian, t_s at byte 12, p from byte 20
    assert struct.unpack_from("<d", data, 12)[0] == m.t_s
    assert struct.unpack_from("<3d", data, 20) == tuple(m.p)


def test_bad_messages_are_refused_with_the_reason() -> None:
    data = encode(_msg())
    with pytest.raises(MessageError, match="version 9"):
        decode(bytes([9]) + data[1:])
    with pytest.raises(MessageError, match="bytes"):
        decode(data[:-1])
    with pytest.raises(MessageError, match="at least"):
        decode(data[:10])
    with pytest.raises(MessageError, match="mission"):
        decode(data, mission=mission_hash("other"))
    nan = bytearray(data)
    nan[20:28] = struct.pack("<d", float("nan"))
    with pytest.raises(MessageError, match="non-finite"):
        decode(bytes(nan))


def test_buffer_keeps_the_newest_and_drops_duplicates_and_reordered() -> None:
    buf = NeighbourBuffer([3, 4], max_age_s=0.1)
    assert buf.put(_msg(3, 1, 1.00))
    assert buf.put(_msg(3, 3, 1.04))
    assert not buf.put(_msg(3, 3, 1.04))  # duplicate
    assert not buf.put(_msg(3, 2, 1.02))  # arrived after a newer one
    assert not buf.put(_msg(9, 1, 1.04))  # not an in-neighbour
    assert (buf.stats.accepted, buf.stats.duplicates, buf.stats.reordered, buf.stats.foreign) == (2, 1, 1, 1)
    assert buf.newest[3].seq == 3
    assert buf.silent(1.05) == [4]  # never heard
    assert buf.put(_msg(4, 1, 1.05))
    assert buf.silent(1.14) == [] and set(buf.usable(1.14)) == {3, 4}
    assert buf.silent(1.145) == [3]  # 105 ms old: beyond the bound, lost
    assert not buf.has_step(1.05) and buf.has_step(1.04)
    assert buf.at(3, 1.00).seq == 1 and buf.at(3, 1.02) is None  # the reordered one was never taken
    assert buf.waiting_for(1.05) == [3] and buf.waiting_for(1.00) == []  # 3 has moved past 1.00
    np.testing.assert_allclose(buf.ages(1.10), [0.06, 0.05])
    buf.forget([3])
    assert buf.sysids == [4] and 3 not in buf.newest
