"""Connection-string parsing and the per-flavour tables."""

import pytest

from swarm_mav.errors import LinkError
from swarm_mav.link import masks
from swarm_mav.link.endpoints import Endpoint, parse_endpoint


@pytest.mark.parametrize("s,expect", [
    ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
    ("udpin::14540", Endpoint("udpin", "127.0.0.1", 14540)),
    ("udpin:14541", Endpoint("udpin", "127.0.0.1", 14541)),
    ("udpout:127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580)),
    ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("tcpin:localhost:5770", Endpoint("tcpin", "localhost", 5770)),
    ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("tcpout://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("udpout://[::1]:14580", Endpoint("udpout", "::1", 14580)),
    ("/dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
    ("/dev/ttyACM0,115200", Endpoint("serial", device="/dev/ttyACM0", baud=115200)),
    ("COM3:57600", Endpoint("serial", device="COM3", baud=57600)),
    ("/dev/ttyUSB1", Endpoint("serial", device="/dev/ttyUSB1", baud=115200)),
    ("serial:///dev/ttyAMA0:921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600)),
])
def test_parse_endpoint_forms(s, expect):
    e = parse_endpoint(s)
    assert (e.kind, e.host, e.port, e.device, e.baud) == (expect.kind, expect.host, expect.port,
                                                          expect.device, expect.baud)
    assert e.text == s
    assert parse_endpoint(e.to_mavutil()).kind == e.kind  # round trip through both syntaxes
    assert parse_endpoint(e.to_mavsdk()).kind == e.kind


@pytest.mark.parametrize("s,match", [
    ("", "empty"), ("udpbcast:1.2.3.4:1", "unknown kind 'udpbcast'"), ("udpout:127.0.0.1:0", "outside 1..65535"),
    ("udpin:127.0.0.1:70000", "outside"), ("tcp:127.0.0.1:http", "not a number"), ("udp", "unknown kind"),
    ("/dev/ttyUSB0:fast", "baud 'fast'"), ("udpin:a:b:c", "HOST:PORT"), ("ftp://x:1", "unknown kind 'ftp'"),
])
def test_parse_endpoint_errors_name_the_string(s, match):
    with pytest.raises(LinkError, match=match) as ei:
        parse_endpoint(s)
    assert repr(s) in str(ei.value) and "allowed" in str(ei.value)


def test_px4_custom_mode_values_match_measured():
    # docs/autopilots.md: PX4 1.18 SIH heartbeats
    measured = {"OFFBOARD": 393216, "AUTO_LOITER": 50593792, "AUTO_TAKEOFF": 33816576,
                "AUTO_RTL": 84148224, "AUTO_LAND": 100925440, "MANUAL": 0x00010000, "POSCTL": 0x00030000,
                "AUTO_MISSION": 0x04040000}
    for name, value in measured.items():
        assert masks.px4_custom_mode(*masks.PX4_MODES[name]) == value
        assert masks.decode_mode("px4", 0x1D, value) == name
    assert masks.encode_mode("px4", "AUTO.LOITER") == (1, 4, 3)
    assert masks.decode_mode("px4", 0x1D, 0x0C000000 | 0x00040000).startswith("PX4_")


def test_arducopter_modes_and_roles():
    for name, num in {"GUIDED": 4, "LOITER": 5, "LAND": 9, "BRAKE": 17, "STABILIZE": 0, "SMART_RTL": 21}.items():
        assert masks.decode_mode("ardupilot", 1, num) == name
        assert masks.encode_mode("ardupilot", name) == (1, num, 0)
    assert masks.role_mode("ardupilot", "offboard") == "GUIDED"
    assert masks.role_mode("ardupilot", "hold") == "BRAKE"
    assert masks.role_mode("px4", "hold") == "AUTO_LOITER"
    assert masks.role_mode("px4", "land") == "AUTO_LAND"
    with pytest.raises(LinkError, match="unknown ArduCopter mode 'OFFBOARD'"):
        masks.encode_mode("ardupilot", "OFFBOARD")
    assert masks.flavour_of(12) == "px4" and masks.flavour_of(3) == "ardupilot" and masks.flavour_of(8) == "generic"


def test_type_masks_from_the_bit_definitions():
    b = masks.POSITION_TARGET_TYPEMASK
    pos, vel, acc = b["X"] | b["Y"] | b["Z"], b["VX"] | b["VY"] | b["VZ"], b["AX"] | b["AY"] | b["AZ"]
    yaw = b["YAW"] | b["YAW_RATE"]
    assert masks.type_mask_for("px4", "acceleration") == pos | vel | yaw == 0x0C3F
    assert masks.type_mask_for("ardupilot", "acceleration") == 0x0C3F
    assert masks.type_mask_for("px4", "velocity") == pos | yaw == 0x0C07
    assert masks.type_mask_for("ardupilot", "velocity") == pos | b["YAW_RATE"] == 0x0807
    assert masks.type_mask_for("px4", "velocity_only") == pos | acc | yaw == 0x0DC7
    assert masks.type_mask_for("px4", "position") == vel | acc | b["YAW_RATE"] == 0x09F8
    # ArduCopter groups are all-or-nothing: every ArduCopter mask sets or clears each group whole
    for m in masks.TYPE_MASK["ardupilot"].values():
        for g in (pos, vel, acc):
            assert m & g in (0, g)
    used = masks.field_used([0x0C3F, 0x0807])
    assert used[0].tolist() == [False] * 6 + [True] * 3 + [False, False]
    assert used[1].tolist() == [False] * 3 + [True] * 7 + [False]
    with pytest.raises(LinkError, match="no type_mask"):
        masks.type_mask_for("px4", "attitude")
