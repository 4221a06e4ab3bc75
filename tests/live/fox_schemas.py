"""Check messages against the Foxglove schemas that ship inside the foxglove-sdk package.

The SDK ships each well-known schema as a protobuf FileDescriptorSet (`Schema.data`, encoding
"protobuf"); protobuf's own runtime turns it into a message class. A protobuf message is valid
when it parses, has no field the schema does not name, and serialises back to the same bytes. A
JSON message on a foxglove.* channel (Foxglove's JSON encoding of the same schema: times as
{sec, nsec}, bytes as base64) is valid when protobuf's JSON parser accepts it, unknown fields
being errors, once its times are put in protobuf's JSON form.
"""

from __future__ import annotations

from datetime import UTC, datetime
from functools import cache
from typing import Any

import foxglove.messages as fm
from google.protobuf import (
    descriptor_pb2,
    descriptor_pool,
    json_format,
    message_factory,
)
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message
from google.protobuf.unknown_fields import UnknownFieldSet

TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def sdk_schema(name: str) -> Any:
    """The foxglove-sdk's own Schema object for 'foxglove.X'."""
    cls = getattr(fm, name.removeprefix("foxglove."))
    return cls.get_schema()


@cache
def message_class(name: str) -> type[Message]:
    fds = descriptor_pb2.FileDescriptorSet.FromString(sdk_schema(name).data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _no_unknown(msg: Message, where: str) -> None:
    if len(UnknownFieldSet(msg)):
        raise AssertionError(f"{where}: fields the schema does not name")
    for fd, value in msg.ListFields():
        if fd.type != FieldDescriptor.TYPE_MESSAGE:
            continue
        items = value if fd.is_repeated else [value]
        for k, sub in enumerate(items):
            _no_unknown(sub, f"{where}.{fd.name}[{k}]")


def decode_protobuf(name: str, data: bytes) -> Message:
    """Parse bytes as the SDK's schema `name`; AssertionError unless they are exactly valid."""
    msg = message_class(name).FromString(data)
    _no_unknown(msg, name)
    if msg.SerializeToString(deterministic=True) != data:
        raise AssertionError(f"{name}: the bytes do not re-serialise identically")
    return msg


def _times_to_proto_json(obj: Any, desc: Descriptor) -> Any:
    """Foxglove JSON ({sec, nsec} times) -> protobuf JSON (RFC 3339 / '1.5s' strings)."""
    if not isinstance(obj, dict):
        return obj
    out = {}
    for key, value in obj.items():
        fd = desc.fields_by_name.get(key)
        if fd is None or fd.message_type is None:
            out[key] = value
            continue
        sub = fd.message_type
        conv = (lambda v, sub=sub: _time(v, sub.full_name)) if sub.full_name in TIME_TYPES else \
            (lambda v, sub=sub: _times_to_proto_json(v, sub))
        out[key] = [conv(v) for v in value] if fd.is_repeated and isinstance(value, list) else conv(value)
    return out


def _time(v: Any, kind: str) -> Any:
    if not (isinstance(v, dict) and set(v) <= {"sec", "nsec"}):
        return v  # let the parser reject it
    sec, nsec = int(v.get("sec", 0)), int(v.get("nsec", 0))
    if not 0 <= nsec < 1_000_000_000:
        raise AssertionError(f"nsec out of range: {nsec}")
    if kind.endswith("Duration"):
        return f"{sec}.{nsec:09d}s"
    base = datetime.fromtimestamp(sec, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{base}.{nsec:09d}Z"


def validate_json(name: str, obj: dict[str, Any]) -> Message:
    """Parse a Foxglove-JSON dict as the SDK's schema `name` (unknown fields are errors)."""
    cls = message_class(name)
    msg = cls()
    json_format.ParseDict(_times_to_proto_json(obj, cls.DESCRIPTOR), msg, ignore_unknown_fields=False)
    return msg


def to_dict(msg: Message) -> dict[str, Any]:
    return json_format.MessageToDict(msg, preserving_proto_field_name=True,
                                     always_print_fields_with_no_presence=False)


def validate_record(path: Any) -> dict[str, int]:
    """Validate every message of an MCAP file on a Foxglove-schema channel against the schema
    foxglove-sdk ships (and that the file's schema record holds the SDK's own bytes), and every
    swarm_mav.* JSON message against its JSON schema. Returns messages checked per schema."""
    import jsonschema
    import orjson
    from mcap.reader import make_reader

    checked: dict[str, int] = {}
    validators: dict[int, Any] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            assert schema is not None, channel.topic
            if schema.name.startswith("foxglove."):
                if channel.message_encoding == "protobuf":
                    assert schema.encoding == "protobuf" and schema.data == sdk_schema(schema.name).data
                    decode_protobuf(schema.name, msg.data)
                else:
                    validate_json(schema.name, orjson.loads(msg.data))
            else:
                v = validators.get(schema.id)
                if v is None:
                    v = validators[schema.id] = jsonschema.Draft202012Validator(orjson.loads(schema.data))
                v.validate(orjson.loads(msg.data))
            checked[schema.name] = checked.get(schema.name, 0) + 1
    return checked
