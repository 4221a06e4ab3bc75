"""Link budget from real frame sizes (measured by encoding with pymavlink)."""

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_mav.errors import LinkError
from swarm_mav.link.budget import frame_bytes, link_budget


def _packed_len(msg, signed):
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if signed:
        mav.signing.secret_key = bytes(32)
        mav.signing.sign_outgoing = True
    return len(msg.pack(mav))


def test_frame_bytes_equal_worst_case_pymavlink_frames():
    # payloads with no trailing zero bytes, so pymavlink cannot truncate them
    sp = mavlink2.MAVLink_set_position_target_local_ned_message(1, 1, 1, 1, 1, *([1.5] * 11))
    lpn = mavlink2.MAVLink_local_position_ned_message(1, *([1.5] * 6))
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 1, 1, 1, 3)
    for signed in (False, True):
        assert frame_bytes("SET_POSITION_TARGET_LOCAL_NED", signed) == _packed_len(sp, signed)
        assert frame_bytes("LOCAL_POSITION_NED", signed) == _packed_len(lpn, signed)
        assert frame_bytes("HEARTBEAT", signed) == _packed_len(hb, signed)
    assert frame_bytes("SET_POSITION_TARGET_LOCAL_NED", True) == 10 + 53 + 2 + 13


def test_radio_57600_six_vehicles_at_50hz_is_over_and_suggested_rate_fits():
    b = link_budget(6, control_rate_hz=50, telemetry_rate_hz=50, signed=True, baud=57600)
    assert b.capacity_bytes_s == 5760
    expected_up = 6 * 78 * 50 + 6 * frame_bytes("HEARTBEAT", True)
    assert b.up_bytes_s == pytest.approx(expected_up)
    assert b.warning and b.utilisation > 1
    # the suggested common rate really lands at the threshold
    again = link_budget(6, control_rate_hz=b.suggested_rate_hz, telemetry_rate_hz=b.suggested_rate_hz,
                        signed=True, baud=57600)
    assert again.utilisation == pytest.approx(0.7)
    assert "70%" in b.message()


def test_max_control_rate_solves_the_threshold():
    b = link_budget(2, control_rate_hz=10, telemetry_rate_hz=5, baud=115200)
    edge = link_budget(2, control_rate_hz=b.max_control_rate_hz, telemetry_rate_hz=5, baud=115200)
    assert edge.utilisation == pytest.approx(0.7)
    assert not b.warning


def test_network_link_has_no_limit_and_full_duplex_bandwidth():
    assert link_budget(1000, control_rate_hz=50, telemetry_rate_hz=50).utilisation is None
    b = link_budget(10, control_rate_hz=50, telemetry_rate_hz=50, bandwidth_bytes_s=1e5)
    assert b.utilisation == pytest.approx(max(b.up_bytes_s, b.down_bytes_s) / 1e5)


@pytest.mark.parametrize("kw,match", [({"control_rate_hz": -1}, "control_rate_hz"),
                                      ({"baud": 0}, "positive"),
                                      ({"telemetry_rate_hz": float("nan")}, "telemetry_rate_hz")])
def test_bad_inputs(kw, match):
    args = dict(control_rate_hz=50, telemetry_rate_hz=50) | kw
    with pytest.raises(LinkError, match=match):
        link_budget(3, **args)
