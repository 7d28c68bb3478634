"""The envelope every payload travels in, and field validation that names the bad field.

A payload is a msgpack map:

    {"v": SCHEMA_VERSION, "type": "mount.goto", "t": <unix s, UTC>, "src": "<sender>",
     "seq": <int>, "body": {...named fields...}}

Message bodies are dataclasses registered with :func:`message`; decoding checks
the payload's size, the envelope, the version, the type, unknown and missing
fields, each field's type, length or size, finiteness and range, then the
message's own ``check()``.  Every failure is a :class:`SchemaError` whose text
says which field is wrong and why (quoting at most a short piece of the value).

Every string, bytes, list and map field is bounded (:func:`spec`'s ``max_len``,
``max_items`` and ``max_bytes``, else the defaults below), so that a hostile
payload cannot make a service hold, repeat or walk an unbounded value.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack

SCHEMA_VERSION = 1
_ENVELOPE_FIELDS = {"v", "type", "t", "src", "seq", "body"}
MESSAGES: dict[str, type["Message"]] = {}

# Size limits (docs/PROTOCOL.md section 2).  The largest legitimate payloads are a model's weights
# (trainer.model: 1.7 MB for models/rl-paper) and an IQ block (sim.hw_iq: samples_per_dwell complex64,
# 16 KiB at the default 2048 samples, 8 MiB at the configuration's maximum of 2**20).
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # a whole payload, checked before it is unpacked
MAX_SRC_LEN = 128                     # the envelope's `src`, "<service>/<instance>"
MAX_STR_LEN = 256                     # a str field without its own max_len (characters)
MAX_BYTES_LEN = 64 * 1024             # a bytes field without its own max_len (bytes)
MAX_ITEMS = 1024                      # a list field without its own max_items
MAX_MAP_BYTES = 16 * 1024             # a map field without its own max_bytes (about its msgpack size)
MAX_MAP_DEPTH = 32                    # maps and lists nested inside a map field
INT_MIN, INT_MAX = -(2 ** 63), 2 ** 64 - 1  # the integers msgpack carries
# While unpacking (before any field is looked at): no map or list anywhere in a payload is longer.
# A million-key map would take half a second to build only to be refused.
MAX_UNPACK_MAP_LEN = 1 << 16
MAX_UNPACK_ARRAY_LEN = 1 << 20

M = TypeVar("M", bound="Message")


class SchemaError(ValueError):
    """A payload that does not match its schema; the message names the field."""


def spec(lo: float | None = None, hi: float | None = None, *, choices: tuple | None = None,
         default: Any = dataclasses.MISSING, finite: bool = True, doc: str = "",
         max_len: int | None = None, max_items: int | None = None, max_bytes: int | None = None) -> Any:
    """Declare a field's range, allowed values, default and size limits.

    max_len: the most characters of a str field (default MAX_STR_LEN), bytes of a bytes field
    (MAX_BYTES_LEN), or of each str element of a list; max_items: the most entries of a list field
    (MAX_ITEMS); max_bytes: the most bytes a map field takes encoded, about (MAX_MAP_BYTES).
    """
    meta = {"lo": lo, "hi": hi, "choices": choices, "finite": finite, "doc": doc,
            "max_len": max_len, "max_items": max_items, "max_bytes": max_bytes}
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
        fields = _fields_of(cls)
        unknown = [k for k in body if k not in fields]
        if unknown:
            raise SchemaError(f"{cls.TYPE}: unknown field(s) {_names(unknown)}; known: {', '.join(fields)}")
        values = {}
        for name, (f, hint, required) in fields.items():
            if name not in body:
                if required:
                    raise SchemaError(f"{cls.TYPE}: missing field {name!r}")
                continue
            values[name] = _check_value(cls.TYPE, name, body[name], hint, f.metadata)
        obj = cls(**values)
        obj.check()
        return obj

    @classmethod
    def from_state(cls: type[M], state: Any) -> M:
        """The message a service's state map carries beside other keys (the mount's state is a
        `mount.state` plus its config): its own fields, checked as from_body checks them."""
        if not isinstance(state, dict):
            raise SchemaError(f"{cls.TYPE}: a state must be a map, got {type(state).__name__}")
        fields = _fields_of(cls)
        return cls.from_body({k: v for k, v in state.items() if k in fields})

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


@functools.lru_cache(maxsize=None)
def _fields_of(cls: type) -> dict[str, tuple[dataclasses.Field, Any, bool]]:
    """name -> (field, its type hint, required) of a message class, worked out once per class
    (typing.get_type_hints costs far more than the rest of a decode)."""
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name], f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
            for f in dataclasses.fields(cls)}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _show(value: Any, limit: int = 60) -> str:
    """A value for an error text: its repr, cut short, and only a summary of a container (a
    rejected value may be a megabyte long or nested a thousand deep)."""
    if isinstance(value, (str, bytes, bytearray)):
        if len(value) <= limit:
            return repr(value)
        unit = "characters" if isinstance(value, str) else "bytes"
        return f"{value[:limit]!r}... ({len(value)} {unit})"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f"an integer of {value.bit_length()} bits"
    if value is None or isinstance(value, (bool, int, float)):
        return repr(value)
    if isinstance(value, (list, tuple, dict)):
        return f"a {type(value).__name__} of {len(value)} item{'' if len(value) == 1 else 's'}"
    return f"a {type(value).__name__}"


def _clip(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _names(keys: Any, most: int = 8) -> str:
    """Unknown field names for an error text: at most `most` of them, each cut short."""
    keys = list(keys)
    first = heapq.nsmallest(most, keys, key=str)  # not a sort: a body may hold a million of them
    shown = ", ".join(_show(k if isinstance(k, (str, bytes)) else str(k), 40) for k in first)
    return shown + (f" and {len(keys) - most} more" if len(keys) > most else "")


def _map_size(where: str, value: dict, limit: int) -> None:
    """Raise SchemaError if a map field takes more than `limit` bytes encoded (counted as msgpack
    would, about), nests deeper than MAX_MAP_DEPTH, or has a key that is not a string.  Stops
    counting as soon as it is over, so a huge map costs no more than a small one."""
    size = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    too_big = SchemaError(f"{where} is larger than its limit of {limit} bytes encoded")
    while stack:
        v, depth = stack.pop()
        if isinstance(v, (dict, list, tuple)):
            if depth >= MAX_MAP_DEPTH:
                raise SchemaError(f"{where} nests maps and lists deeper than {MAX_MAP_DEPTH} levels")
            size += 5
            if size + len(v) > limit:  # every entry takes a byte at least: refused before it is walked
                raise too_big
            if isinstance(v, dict):
                for k, item in v.items():
                    if not isinstance(k, str):
                        raise SchemaError(f"{where} has a key that is not a string: {_show(k)}")
                    size += 5 + (len(k) if k.isascii() else len(k.encode("utf-8", "surrogatepass")))
                    if size > limit:
                        raise too_big
                    stack.append((item, depth + 1))
            else:
                stack.extend((item, depth + 1) for item in v)
            continue
        if isinstance(v, str):
            size += 5 + (len(v) if v.isascii() else len(v.encode("utf-8", "surrogatepass")))
        elif isinstance(v, (bytes, bytearray, memoryview)):
            size += 5 + len(v)
        elif isinstance(v, msgpack.ExtType):
            size += 6 + len(v.data)
        else:  # numbers, booleans, nil, timestamps
            size += 9
        if size > limit:
            raise too_big


@functools.lru_cache(maxsize=None)
def _shape(tp: Any) -> tuple[Any, Any, tuple, bool]:
    """(type, origin, args, nil allowed) of a declared type; for `X | None`, those of X."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)][0]
        return inner, typing.get_origin(inner), typing.get_args(inner), type(None) in args
    return tp, origin, args, False


def _check_value(mtype: str, name: str, value: Any, tp: Any, meta: Any) -> Any:
    tp, origin, args, nil = _shape(tp)
    if value is None and nil:
        return None
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise SchemaError(f"{mtype}: field {name!r} must be a list, got {type(value).__name__}")
        limit = meta.get("max_items") or MAX_ITEMS
        if len(value) > limit:
            raise SchemaError(f"{mtype}: field {name!r} has {len(value)} items; the limit is {limit}")
        return [_check_value(mtype, f"{name}[{i}]", v, args[0], meta) for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise SchemaError(f"{mtype}: field {name!r} must be a map, got {type(value).__name__}")
        _map_size(f"{mtype}: field {name!r}", value, meta.get("max_bytes") or MAX_MAP_BYTES)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise SchemaError(f"{mtype}: field {name!r} must be true or false, got {_show(value)}")
        return value
    if tp is float or tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SchemaError(f"{mtype}: field {name!r} must be a number, got {type(value).__name__} {_show(value)}")
        if tp is int and not isinstance(value, int):
            if not (math.isfinite(value) and float(value).is_integer()):
                raise SchemaError(f"{mtype}: field {name!r} must be an integer, got {value!r}")
            value = int(value)
        if tp is int and not INT_MIN <= value <= INT_MAX:  # 1e300 is integral, but no reply could carry it
            raise SchemaError(f"{mtype}: field {name!r} = {_show(value)} is not a 64-bit integer")
        if meta.get("finite", True) and not math.isfinite(value):
            raise SchemaError(f"{mtype}: field {name!r} must be a finite number, got {value!r}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and value < lo or hi is not None and value > hi:
            raise SchemaError(f"{mtype}: field {name!r} = {_show(value)} is out of range [{lo}, {hi}]")
        return float(value) if tp is float else value
    if tp is str:
        if not isinstance(value, str):
            raise SchemaError(f"{mtype}: field {name!r} must be a string, got {type(value).__name__}")
        limit = meta.get("max_len") or MAX_STR_LEN
        if len(value) > limit:
            raise SchemaError(f"{mtype}: field {name!r} is {len(value)} characters long; the limit is {limit}")
    elif tp is bytes:
        if not isinstance(value, (bytes, bytearray)):
            raise SchemaError(f"{mtype}: field {name!r} must be bytes, got {type(value).__name__}")
        limit = meta.get("max_len") or MAX_BYTES_LEN
        if len(value) > limit:
            raise SchemaError(f"{mtype}: field {name!r} is {len(value)} bytes long; the limit is {limit} bytes")
        value = bytes(value)
    elif tp is Any:
        return value
    else:  # pragma: no cover - a declaration mistake, not bad input
        raise TypeError(f"{mtype}: field {name!r}: unsupported declared type {_type_name(tp)}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise SchemaError(f"{mtype}: field {name!r} = {_show(value)} is not one of {', '.join(map(repr, choices))}")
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
    data = bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise SchemaError(f"payload is {len(data)} bytes long; the limit is {MAX_PAYLOAD_BYTES} bytes")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, max_map_len=MAX_UNPACK_MAP_LEN,
                              max_array_len=MAX_UNPACK_ARRAY_LEN)
    except Exception as exc:  # msgpack raises several types
        raise SchemaError(f"payload is not valid msgpack: {_clip(str(exc))}") from None
    if not isinstance(obj, dict):
        raise SchemaError(f"envelope must be a map, got {type(obj).__name__}")
    missing = sorted(_ENVELOPE_FIELDS - obj.keys())
    if missing:
        raise SchemaError(f"envelope: missing field(s) {', '.join(map(repr, missing))}")
    extra = [k for k in obj if k not in _ENVELOPE_FIELDS]
    if extra:
        raise SchemaError(f"envelope: unknown field(s) {_names(extra)}")
    if type(obj["v"]) is not int or obj["v"] != SCHEMA_VERSION:
        raise SchemaError(f"envelope: field 'v' is schema version {_show(obj['v'])}; this build speaks {SCHEMA_VERSION}")
    for name, kinds in (("type", str), ("src", str), ("seq", int), ("t", (int, float))):
        if isinstance(obj[name], bool) or not isinstance(obj[name], kinds):
            raise SchemaError(f"envelope: field {name!r} has the wrong type {type(obj[name]).__name__}")
    if len(obj["src"]) > MAX_SRC_LEN:
        raise SchemaError(f"envelope: field 'src' is {len(obj['src'])} characters long; the limit is {MAX_SRC_LEN}")
    if not math.isfinite(obj["t"]):
        raise SchemaError("envelope: field 't' must be a finite time")
    return Envelope(obj["type"], float(obj["t"]), obj["src"], obj["seq"], obj["v"]), obj["body"]


def decode(payload: bytes | bytearray | memoryview, expect: type[M] | None = None) -> tuple[Envelope, Message]:
    """Unpack, check the envelope and validate the body against its declared type."""
    env, body = decode_raw(payload)
    cls = MESSAGES.get(env.type)
    if cls is None:
        raise SchemaError(f"envelope: unknown message type {_show(env.type)}")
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
