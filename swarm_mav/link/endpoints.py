"""Connection strings, parsed once at the edge into a typed, frozen ``Endpoint``.

Accepted (pymavlink ``mavutil`` syntax, plus MAVSDK-style URLs):

- ``udpin:HOST:PORT``  listen; vehicles send here (PX4 SITL's offboard link). ``udp:`` means the
  same, as in ``mavutil.mavlink_connection``. MAVSDK ``udpin://HOST:PORT`` too.
- ``udpout:HOST:PORT`` send to a vehicle listening there (MAVSDK ``udpout://``).
- ``tcp:HOST:PORT``    connect to a TCP server (ArduPilot SITL SERIAL0, 5760). MAVSDK ``tcpout://``
  and the older ``tcp://`` too.
- ``tcpin:HOST:PORT``  listen for TCP clients (MAVSDK ``tcpin://``).
- serial: ``/dev/ttyUSB0:57600``, ``/dev/ttyACM0,115200``, ``COM3:57600``, ``serial:///dev/ttyUSB0:57600``;
  the baud defaults to 115200 as in mavutil.

A missing host (``udpin::14540`` or ``udpin:14540``) means loopback, never every interface.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from swarm_mav.errors import LinkError

__all__ = ["Endpoint", "EndpointKind", "parse_endpoint", "LOOPBACK", "DEFAULT_BAUD"]

EndpointKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]
LOOPBACK = "127.0.0.1"
DEFAULT_BAUD = 115200  # mavutil.mavlink_connection(baud=115200)

_ALLOWED = (
    "udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT (= udpin), tcp:HOST:PORT, tcpin:HOST:PORT, "
    "a serial device with baud such as /dev/ttyUSB0:57600, /dev/ttyACM0,115200 or COM3:57600, "
    "or the MAVSDK forms udpin://, udpout://, tcpin://, tcpout://, serial://"
)

# scheme -> kind; the MAVSDK URL forms map onto the same kinds.
_SCHEMES: dict[str, EndpointKind] = {
    "udpin": "udpin", "udp": "udpin", "udpout": "udpout",
    "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin",
}
_SERIAL_RE = re.compile(r"^(?P<dev>(?:/dev/[^:,]+)|(?:COM\d+))(?:[:,](?P<baud>[^:,]*))?$", re.IGNORECASE)


@dataclass(frozen=True, slots=True)
class Endpoint:
    """One parsed connection. ``host``/``port`` for network kinds, ``device``/``baud`` for serial."""

    kind: EndpointKind
    host: str = LOOPBACK
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""  # the string it came from, for error messages

    @property
    def is_network(self) -> bool:
        return self.kind != "serial"

    @property
    def is_listener(self) -> bool:
        """True when vehicles come to us (we learn each vehicle's address from what it sends)."""
        return self.kind in ("udpin", "tcpin")

    @property
    def is_stream(self) -> bool:
        """TCP and serial carry a byte stream that must be split into frames."""
        return self.kind in ("tcp", "tcpin", "serial")

    @property
    def _host(self) -> str:
        return f"[{self.host}]" if ":" in self.host else self.host

    def to_mavutil(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self._host}:{self.port}"

    def to_mavsdk(self) -> str:
        """The MAVSDK 4.x connection URL (``tcpout://`` is its TCP client form)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[self.kind]
        return f"{scheme}://{self._host}:{self.port}"


def _bad(s: str, why: str) -> LinkError:
    return LinkError(f"bad connection string {s!r}: {why}; allowed: {_ALLOWED}")


def _port(s: str, text: str, kind: EndpointKind) -> int:
    if not text.isdigit():
        raise _bad(s, f"port {text!r} is not a number")
    port = int(text)
    # Port 0 only makes sense for a listener (the OS picks one; Link reports it).
    lo = 0 if kind in ("udpin", "tcpin") else 1
    if not lo <= port <= 65535:
        raise _bad(s, f"port {port} is outside {lo}..65535")
    return port


def _serial(s: str, body: str) -> Endpoint:
    m = _SERIAL_RE.match(body)
    if m is None:
        raise _bad(s, "not a serial device")
    baud_text = m.group("baud")
    if baud_text is None:
        baud = DEFAULT_BAUD
    elif baud_text.isdigit() and int(baud_text) > 0:
        baud = int(baud_text)
    else:
        raise _bad(s, f"baud {baud_text!r} is not a positive integer")
    return Endpoint(kind="serial", device=m.group("dev"), baud=baud, text=s)


def parse_endpoint(s: str) -> Endpoint:
    """Parse one connection string; raise ``LinkError`` naming the string and the allowed forms."""
    if not isinstance(s, str) or not s.strip():
        raise _bad(str(s), "empty")
    s = s.strip()
    if s.lower().startswith("serial://"):
        return _serial(s, s[len("serial://"):])
    if s.startswith("/dev/") or re.match(r"^COM\d+", s, re.IGNORECASE):
        return _serial(s, s)
    scheme, sep, rest = s.partition(":")
    kind = _SCHEMES.get(scheme.lower())
    if not sep or kind is None:
        raise _bad(s, f"unknown kind {scheme!r}")
    if rest.startswith("//"):
        rest = rest[2:]
    # HOST:PORT, :PORT or PORT; IPv6 in brackets, [::1]:PORT.
    m = re.match(r"^(?:\[(?P<h6>[^\]]+)\]|(?P<h>[^:]*)):(?P<p>[^:]*)$", rest) or re.match(r"^(?P<p>\d+)$", rest)
    if m is None:
        raise _bad(s, "expected HOST:PORT")
    host = (m.groupdict().get("h6") or m.groupdict().get("h") or "").strip() or LOOPBACK
    if any(c.isspace() for c in host) or "/" in host:
        raise _bad(s, f"host {host!r} is not a host name or address")
    return Endpoint(kind=kind, host=host, port=_port(s, m.group("p"), kind), text=s)
