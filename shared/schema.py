"""The envelope every payload travels in, and field validation that names the bad field.

A payload is a msgpack map:

    {"v": SCHEMA_VERSION, "type": "mount.goto", "t": <unix s, UTC>, "src": "<sender>",
     "seq": <int>, "body": {...named fields...}}

Message bodies are dataclasses registered with :func:`message`; decoding checks
the envelope, the version, the type, unknown and missing fields, each field's
type, finiteness and range, then the message's own ``check()``.  Every failure
is a :class:`SchemaError` whose text says which field is wrong and why.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack

SCHEMA_VERSION = 1
_ENVELOPE_FIELDS = {"v", "type", "t", "src", "seq", "body"}
MESSAGES: dict[str, type["Message"]] = {}

M = TypeVar("M", bound="Message")


class SchemaError(ValueError):
    """A payload that does not match its schema; the message names the field."""


def spec(lo: float | None = None, hi: float | None = None, *, choices: tuple | None = None,
         default: Any = dataclasses.MISSING, finite: bool = True, doc: str = "") -> Any:
    """Declare a field's range, allowed values and default."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "finite": finite, "doc": doc}
    if isinstance(default, (list, dict)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class Message:
    """Base of all message bodies; subclasses are dataclasses decorated with @message."""

    TYPE: ClassVar[str] = ""

    def check(self) -> None:
        """Cross-field validation; raise SchemaError naming the fields."""

    def to_body(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_body(cls: type[M], body: Any) -> M:
        if not isinstance(body, dict):
            raise SchemaError(f"{cls.TYPE}: body must be a map, got {type(body).__name__}")
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in body if k not in fields)
        if unknown:
            raise SchemaError(f"{cls.TYPE}: unknown field(s) {', '.join(map(repr, unknown))}; "
                              f"known: {', '.join(fields)}")
        values = {}
        for name, f in fields.items():
            if name not in body:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    raise SchemaError(f"{cls.TYPE}: missing field {name!r}")
                continue
            values[name] = _check_value(cls.TYPE, name, body[name], hints[name], f.metadata)
        obj = cls(**values)
        obj.check()
        return obj

    def validate(self: M) -> M:
        """Check a locally built message as a decoder would (raises SchemaError)."""
        return type(self).from_body(self.to_body())


def message(type_name: str):
    """Class decorator: make a dataclass message and register its type name."""

    def wrap(cls):
        cls = dataclass(cls)
        cls.TYPE = type_name
        if type_name in MESSAGES:
            raise RuntimeError(f"message type {type_name!r} declared twice")
        MESSAGES[type_name] = cls
        return cls

    return wrap


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _check_value(mtype: str, name: str, value: Any, tp: Any, meta: Any) -> Any:
    where = f"{mtype}: field {name!r}"
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _check_value(mtype, name, value, inner[0], meta)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise SchemaError(f"{where} must be a list, got {type(value).__name__}")
        return [_check_value(mtype, f"{name}[{i}]", v, args[0], meta) for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise SchemaError(f"{where} must be a map, got {type(value).__name__}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise SchemaError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is float or tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SchemaError(f"{where} must be a number, got {type(value).__name__} {value!r}")
        if tp is int and not isinstance(value, int):
            if not (math.isfinite(value) and float(value).is_integer()):
                raise SchemaError(f"{where} must be an integer, got {value!r}")
            value = int(value)
        if meta.get("finite", True) and not math.isfinite(value):
            raise SchemaError(f"{where} must be a finite number, got {value!r}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and value < lo or hi is not None and value > hi:
            raise SchemaError(f"{where} = {value!r} is out of range [{lo}, {hi}]")
        return float(value) if tp is float else value
    if tp is str:
        if not isinstance(value, str):
            raise SchemaError(f"{where} must be a string, got {type(value).__name__}")
    elif tp is bytes:
        if not isinstance(value, (bytes, bytearray)):
            raise SchemaError(f"{where} must be bytes, got {type(value).__name__}")
        value = bytes(value)
    elif tp is Any:
        return value
    else:  # pragma: no cover - a declaration mistake, not bad input
        raise TypeError(f"{where}: unsupported declared type {_type_name(tp)}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise SchemaError(f"{where} = {value!r} is not one of {', '.join(map(repr, choices))}")
    return value


@dataclass(frozen=True)
class Envelope:
    type: str
    t: float
    src: str
    seq: int
    v: int = SCHEMA_VERSION


def encode(msg: Message, *, src: str, seq: int, t: float) -> bytes:
    """Pack a message body in its envelope (msgpack)."""
    return msgpack.packb({"v": SCHEMA_VERSION, "type": msg.TYPE, "t": float(t), "src": src,
                          "seq": int(seq), "body": msg.to_body()}, use_bin_type=True)


def decode_raw(payload: bytes | bytearray | memoryview) -> tuple[Envelope, dict]:
    """Unpack and check the envelope only; the body is returned as a plain map."""
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types
        raise SchemaError(f"payload is not valid msgpack: {exc}") from None
    if not isinstance(obj, dict):
        raise SchemaError(f"envelope must be a map, got {type(obj).__name__}")
    missing = sorted(_ENVELOPE_FIELDS - obj.keys())
    if missing:
        raise SchemaError(f"envelope: missing field(s) {', '.join(map(repr, missing))}")
    extra = sorted(str(k) for k in obj.keys() - _ENVELOPE_FIELDS)
    if extra:
        raise SchemaError(f"envelope: unknown field(s) {', '.join(map(repr, extra))}")
    if type(obj["v"]) is not int or obj["v"] != SCHEMA_VERSION:
        raise SchemaError(f"envelope: field 'v' is schema version {obj['v']!r}; this build speaks {SCHEMA_VERSION}")
    for name, kinds in (("type", str), ("src", str), ("seq", int), ("t", (int, float))):
        if isinstance(obj[name], bool) or not isinstance(obj[name], kinds):
            raise SchemaError(f"envelope: field {name!r} has the wrong type {type(obj[name]).__name__}")
    if not math.isfinite(obj["t"]):
        raise SchemaError("envelope: field 't' must be a finite time")
    return Envelope(obj["type"], float(obj["t"]), obj["src"], obj["seq"], obj["v"]), obj["body"]


def decode(payload: bytes | bytearray | memoryview, expect: type[M] | None = None) -> tuple[Envelope, Message]:
    """Unpack, check the envelope and validate the body against its declared type."""
    env, body = decode_raw(payload)
    cls = MESSAGES.get(env.type)
    if cls is None:
        raise SchemaError(f"envelope: unknown message type {env.type!r}")
    if expect is not None and cls is not expect:
        raise SchemaError(f"expected a {expect.TYPE!r} message, got {env.type!r}")
    return env, cls.from_body(body)


def to_jsonable(obj: Any) -> Any:
    """Bytes and other msgpack-only values made printable (for `beamlock echo`)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return {"bytes": len(obj)}
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj
