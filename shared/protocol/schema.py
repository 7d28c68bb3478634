"""The envelope every payload travels in, and field validation that names the bad field.

A payload is a msgpack map:

    {"v": SCHEMA_VERSION, "type": "mount.goto", "t": <unix s, UTC>, "src": "<sender>",
     "seq": <int>, "body": {...named fields...}}

Message bodies are msgspec Structs registered with :func:`message`, their limits in
their field types (shared/fields.py); decoding checks the payload's size, the
envelope, the version and the type, then msgspec checks the body (unknown and
missing fields, each field's type, length, finiteness and range), then the map
fields' sizes and the message's own ``check()``.  Every failure is a
:class:`SchemaError` whose text says which field is wrong and why.

Every string, bytes, list and map field is bounded (tests/test_schema.py checks
that each declares its limit), so that a hostile payload cannot make a service
hold, repeat or walk an unbounded value.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack
import msgspec

from shared.fields import SchemaError, _clip, _names, _show, check_maps, error_text

SCHEMA_VERSION = 6  # 6: sdr.snr carries the RFI flags (flagged, flagged_bins, quality), agent.step the dwells' (scan_quality, aim_quality); 5: trainer.progress and a job's curve points carry the held-out evaluation's median_mae_deg,
# lost and episodes, and agent.step the signal the step kept; 4: mount.goto may carry near_az_deg (the cable wrap's turn); 3: the session phase WAIT, a
# reply's `data` may be `unreachable`; 2: a reply's `data` is a typed answer tagged by `kind`, mount.state has `fault`
_ENVELOPE_FIELDS = {"v", "type", "t", "src", "seq", "body"}
MESSAGES: dict[str, type["Message"]] = {}

# Size limits (docs/PROTOCOL.md section 2).  The largest legitimate payloads are a model's weights
# (trainer.model: 1.7 MB for models/rl-paper) and an IQ block (sim.hw_iq: samples_per_dwell complex64,
# 16 KiB at the default 2048 samples, 8 MiB at the configuration's maximum of 2**20).  A field's own
# limits are shared/fields.py's.
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # a whole payload, checked before it is unpacked
MAX_SRC_LEN = 128                     # the envelope's `src`, "<service>/<instance>"
# While unpacking (before any field is looked at): no map or list anywhere in a payload is longer.
# A million-key map would take half a second to build only to be refused.
MAX_UNPACK_MAP_LEN = 1 << 16
MAX_UNPACK_ARRAY_LEN = 1 << 20

M = TypeVar("M", bound="Message")
_NATIVE = (bytes, bytearray)  # msgpack carries bytes: a string in a bytes field is refused, not decoded


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of all message bodies; subclasses are registered with @message."""

    TYPE: ClassVar[str] = ""

    def check(self) -> None:
        """Cross-field validation; raise SchemaError naming the fields."""

    def to_body(self) -> dict[str, Any]:
        return msgspec.structs.asdict(self)

    @classmethod
    def from_body(cls: type[M], body: Any) -> M:
        if not isinstance(body, dict):
            raise SchemaError(f"{cls.TYPE}: body must be a map, got {type(body).__name__}")
        try:
            obj = msgspec.convert(body, cls, builtin_types=_NATIVE)  # no base64 text for bytes
        except msgspec.ValidationError as exc:
            unknown = [k for k in body if k not in cls.__struct_fields__]
            if unknown:  # all of them, not msgspec's first, and what is known
                raise SchemaError(f"{cls.TYPE}: unknown field(s) {_names(unknown)}; "
                                  f"known: {', '.join(cls.__struct_fields__)}") from None
            raise SchemaError(error_text(exc, cls, cls.TYPE, data=body)) from None
        check_maps(obj, cls.TYPE)
        obj.check()
        return obj

    @classmethod
    def from_state(cls: type[M], state: Any) -> M:
        """The message a service's state map carries beside other keys (the mount's state is a
        `mount.state` plus its config): its own fields, checked as from_body checks them."""
        if not isinstance(state, dict):
            raise SchemaError(f"{cls.TYPE}: a state must be a map, got {type(state).__name__}")
        return cls.from_body({k: v for k, v in state.items() if k in cls.__struct_fields__})

    def validate(self: M) -> M:
        """Check a locally built message as a decoder would (raises SchemaError)."""
        return type(self).from_body(self.to_body())


def message(type_name: str):
    """Class decorator: register a message class under its type name."""

    def wrap(cls):
        cls.TYPE = type_name
        if type_name in MESSAGES:
            raise RuntimeError(f"message type {type_name!r} declared twice")
        MESSAGES[type_name] = cls
        return cls

    return wrap


@dataclass(frozen=True)
class Envelope:
    type: str
    t: float
    src: str  # what the sender says it is: nothing vouches for it
    seq: int
    v: int = SCHEMA_VERSION
    # Not on the wire: a command's login, from its key's by/<login> (the bus that serves it sets it).
    # A secured router lets each login send only its own, so this one is vouched for, where src is not.
    login: str = ""


def encode(msg: Message, *, src: str, seq: int, t: float) -> bytes:
    """Pack a message body in its envelope.  msgspec's msgpack encoder writes the Struct directly,
    byte for byte what the `msgpack` package makes of its to_body() (tests/test_schema.py checks
    it), three times faster; a fresh encoder state each call, as services encode from threads."""
    return msgspec.msgpack.encode({"v": SCHEMA_VERSION, "type": msg.TYPE, "t": float(t), "src": src,
                                   "seq": int(seq), "body": msg}, enc_hook=_numpy_scalar)


def _numpy_scalar(obj: Any) -> Any:
    """A numpy scalar in a body (a float a service computed with numpy) as its Python number."""
    if type(obj).__module__ == "numpy" and hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"cannot encode a {type(obj).__name__}")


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


# --- the largest payload a type can be -----------------------------------------------------------

_HEAD = 5  # the most msgpack spends on a string's, bytes', list's or map's length (and on a number: 9)


def _max_bytes_of(t: Any) -> int:
    """The most bytes a value of msgspec type `t` encodes to in msgpack, from its limits (a string's
    characters at 4 bytes each in UTF-8); unbounded where the type is (raises: every field here has a
    limit, shared/fields.py)."""
    import msgspec.inspect as mi

    if isinstance(t, mi.Metadata):
        extra = t.extra or {}
        return _HEAD + extra["max_bytes"] if "max_bytes" in extra else _max_bytes_of(t.type)
    if isinstance(t, mi.StructType):
        return _HEAD + sum(_HEAD + 4 * len(f.encode_name) + _max_bytes_of(f.type) for f in t.fields)
    if isinstance(t, mi.UnionType):
        return max(_max_bytes_of(x) for x in t.types)
    if isinstance(t, (mi.FloatType, mi.IntType, mi.BoolType, mi.NoneType)):
        return 9
    if isinstance(t, mi.LiteralType):
        return max(_HEAD + 4 * len(str(v)) for v in t.values)
    if isinstance(t, mi.EnumType):
        return max(_HEAD + 4 * len(str(m.value)) for m in t.cls)
    n = getattr(t, "max_length", None)
    if n is None:
        raise TypeError(f"{t} has no length limit: its largest payload is unbounded")
    if isinstance(t, mi.StrType):
        return _HEAD + 4 * n
    if isinstance(t, (mi.BytesType, mi.DictType)):
        return _HEAD + n
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return _HEAD + n * _max_bytes_of(t.item_type)
    raise TypeError(f"no size bound for {t}")


@functools.lru_cache(maxsize=None)  # one per message type, asked on every request
def max_payload_bytes(cls: type[Message]) -> int:
    """The most bytes a valid message of type `cls` can take on the wire, envelope included, and never
    more than MAX_PAYLOAD_BYTES: what a receiver refuses beyond before it unpacks anything."""
    import msgspec.inspect as mi

    envelope = _HEAD + sum(_HEAD + len(k) for k in _ENVELOPE_FIELDS) + 3 * 9 + 2 * _HEAD + 4 * (len(cls.TYPE)
                                                                                              + MAX_SRC_LEN)
    return min(MAX_PAYLOAD_BYTES, envelope + _max_bytes_of(mi.type_info(cls)))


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
