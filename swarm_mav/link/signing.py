"""MAVLink 2 message signing (the MAVLink 2 spec, "Message signing"): incompat flag 0x01, then
link_id (1 byte), a 48-bit timestamp in 10 us units since 2015-01-01 00:00 UTC, and the first 6
bytes of SHA-256(secret_key + header + payload + crc + link_id + timestamp)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

from swarm_mav.errors import LinkError
from swarm_mav.link.framing import HEADER_LEN_V2, IFLAG_SIGNED, SIGNATURE_LEN

__all__ = ["Signer", "SignatureChecker", "signing_timestamp_now", "load_signing_key", "key_from_text",
           "verify_signature"]

# 2015-01-01T00:00:00Z, the signing epoch.
_SIGNING_EPOCH_S = 1420070400


def signing_timestamp_now() -> int:
    """Now, in 10 us units since 2015-01-01 (the MAVLink 2 signing clock)."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)


def key_from_text(text: str) -> bytes:
    """64 hex digits -> those 32 bytes; anything else is a passphrase -> SHA-256(passphrase),
    as MAVProxy's ``signing setup PASSPHRASE`` derives its key."""
    t = text.strip()
    if not t:
        raise LinkError("signing key is empty")
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return hashlib.sha256(t.encode("utf-8")).digest()


def load_signing_key(path: str) -> bytes:
    """Read a signing key file: exactly 32 bytes that are not all printable ASCII -> a raw key;
    otherwise text, see ``key_from_text`` (64 hex digits, or a passphrase hashed with SHA-256)."""
    try:
        with open(path, "rb") as f:
            data = f.read(4097)
    except OSError as e:
        raise LinkError(f"cannot read signing key file {path}: {e.strerror}") from None
    if len(data) == 32 and not all(32 <= b < 127 for b in data):
        return data
    try:
        return key_from_text(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise LinkError(f"signing key file {path} is neither 32 raw bytes nor text "
                        f"({len(data)} bytes)") from None
    except LinkError as e:
        raise LinkError(f"signing key file {path}: {e}") from None


@dataclass
class Signer:
    """Outgoing signing state: key, link_id and a strictly increasing 48-bit timestamp."""
    key: bytes
    link_id: int = 0
    timestamp: int = 0

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise LinkError(f"signing key must be 32 bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise LinkError(f"signing link_id must be 0..255, got {self.link_id}")

    def take(self, n: int) -> int:
        """Reserve n consecutive timestamps, never behind the clock nor behind the last one."""
        ts = max(self.timestamp, signing_timestamp_now())
        self.timestamp = ts + n
        return ts

    def sign(self, unsigned_frame: bytes | bytearray, ts: int) -> bytes:
        """Append link_id, timestamp and signature to a frame whose header has IFLAG_SIGNED set."""
        tail = bytes((self.link_id,)) + ts.to_bytes(6, "little")
        body = bytes(unsigned_frame) + tail
        return body + hashlib.sha256(self.key + body).digest()[:6]


@dataclass
class SignatureChecker:
    """Incoming check, as pymavlink's ``check_signature``: per (link_id, sysid, compid) stream a
    timestamp must increase; a new stream may be at most one minute behind our clock."""
    key: bytes
    stream_ts: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def check(self, frame: bytes) -> bool:
        if len(frame) < HEADER_LEN_V2 + 2 + SIGNATURE_LEN:
            return False
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        k = (link_id, frame[5], frame[6])
        last = self.stream_ts.get(k)
        if last is not None and ts <= last:
            return False
        if last is None and ts + 6_000_000 < signing_timestamp_now():
            return False
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return False
        self.stream_ts[k] = ts
        return True


def verify_signature(key: bytes, frame: bytes) -> bool:
    """Signature bytes only (no replay window): SHA-256(key + frame[:-6])[:6] == frame[-6:]."""
    return (len(frame) > SIGNATURE_LEN and bool(frame[2] & IFLAG_SIGNED)
            and hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:])


