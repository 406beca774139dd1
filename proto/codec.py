"""Wire codec: msgspec msgpack on Zenoh, strict decoding into the type registered for a key.

`decode(key, payload)` is the only way services turn bytes into messages. Any failure (garbage
bytes, truncation, wrong field types, wrong array sizes, NaN where a finite number is required,
a key with no registered type) raises `ProtoDecodeError`, which names the key and the reason, so
the runtime can count and log it without crashing. JSON helpers serve the recorder and tools.
"""

from __future__ import annotations

import json
from functools import cache
from typing import Any, Final, TypeVar

import msgspec

from proto import keys
from proto.messages import Message

M = TypeVar("M", bound=Message)

# Zenoh sample encoding of every footpath payload; the schema suffix names the message type.
ENCODING_PREFIX: Final = "application/msgpack"


class ProtoDecodeError(ValueError):
    """A payload could not be decoded strictly into the type registered for its key."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


_encoder = msgspec.msgpack.Encoder()
_json_encoder = msgspec.json.Encoder()


@cache
def _decoder(tp: type[Message]) -> msgspec.msgpack.Decoder[Any]:
    return msgspec.msgpack.Decoder(tp)


@cache
def _json_decoder(tp: type[Message]) -> msgspec.json.Decoder[Any]:
    return msgspec.json.Decoder(tp)


def encoding_for(tp: type[Message]) -> str:
    """The Zenoh encoding string for a message type, e.g. `application/msgpack;footpath.Path`."""
    return f"{ENCODING_PREFIX};footpath.{tp.__name__}"


def encode(msg: Message) -> bytes:
    """Serialise a message to msgpack."""
    return _encoder.encode(msg)


def decode_as(tp: type[M], payload: bytes, key: str = "<bytes>") -> M:
    """Decode `payload` strictly as `tp`; raise `ProtoDecodeError` on any problem."""
    try:
        msg: M = _decoder(tp).decode(payload)
    except (msgspec.DecodeError, ValueError, TypeError) as exc:
        raise ProtoDecodeError(key, f"not a valid {tp.__name__}: {exc}") from None
    return msg


def decode(key: str, payload: bytes) -> Message:
    """Decode a sample received on `key` into the key's registered type."""
    try:
        tp = keys.type_for_key(key)
    except keys.KeyExprError as exc:
        raise ProtoDecodeError(key, str(exc)) from None
    return decode_as(tp, payload, key)


def to_json(msg: Message) -> bytes:
    """JSON form of a message (bytes fields as base64), as the recorder stores it."""
    return _json_encoder.encode(msg)


def from_json(tp: type[M], data: bytes, key: str = "<json>") -> M:
    """Decode the JSON form strictly as `tp`; raise `ProtoDecodeError` on any problem."""
    try:
        msg: M = _json_decoder(tp).decode(data)
    except (msgspec.DecodeError, ValueError, TypeError) as exc:
        raise ProtoDecodeError(key, f"not a valid {tp.__name__}: {exc}") from None
    return msg


@cache
def json_schema(tp: type[Message]) -> dict[str, Any]:
    """JSON schema of a message type with the type itself at the root (not a `$ref`).

    Foxglove and most validators want `{"type": "object", ...}` at the root; msgspec emits a
    `$ref` into `$defs`, so the referenced definition is hoisted and `$defs` kept beside it.
    """
    raw = msgspec.json.schema(tp)
    name = raw["$ref"].split("/")[-1]
    root: dict[str, Any] = dict(raw["$defs"][name])
    root["$defs"] = raw["$defs"]
    root["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return root


def json_schema_bytes(tp: type[Message]) -> bytes:
    return json.dumps(json_schema(tp), sort_keys=True).encode()
