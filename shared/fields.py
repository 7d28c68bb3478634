"""A field's type with its limits, and the text of a value that breaks them, for messages
(shared/protocol/schema.py), the configuration (shared/config.py) and scenarios alike.

Fields are msgspec Struct fields whose types carry their limits (`Annotated[float, Meta(ge=..,
le=..)]`, built by the helpers below); msgspec checks them (`msgspec.convert` on what was decoded
or read), and `error_text` turns its error into one that names the message or section, the field
and the limit.  Every string, bytes, list and map field is bounded, so that a hostile value cannot
make a service hold, repeat or walk an unbounded one; a float is finite unless declared otherwise.
What msgspec cannot say in a type (a map's size encoded, its depth) is declared in the type's
`Meta.extra` and checked by `check_maps`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import heapq
import math
import re
import sys
import types
import typing
from typing import Annotated, Any, Literal

import msgpack
import msgspec
from msgspec import Meta

# A field's size limits, where it names none (docs/PROTOCOL.md section 2).
MAX_STR_LEN = 256                     # a str field without its own limit (characters)
MAX_BYTES_LEN = 64 * 1024             # a bytes field without its own limit (bytes)
MAX_ITEMS = 1024                      # a list field without its own limit
MAX_MAP_BYTES = 16 * 1024             # a map field without its own limit (about its msgpack size)
MAX_MAP_DEPTH = 32                    # maps and lists nested inside a map field
INT_MIN, INT_MAX = -(2 ** 63), 2 ** 63 - 1  # signed 64-bit: what msgspec bounds (msgpack carries up to 2**64 - 1)
_FLOAT_MAX = sys.float_info.max       # a bound of +-this refuses NaN and the infinities


class SchemaError(ValueError):
    """A payload or file that does not match its schema; the message names the field."""


def real(lo: float | None = None, hi: float | None = None, *, finite: bool = True) -> Any:
    """A float in [lo, hi]; finite (no NaN, no infinity) unless finite=False."""
    if not finite:
        return float
    return Annotated[float, Meta(ge=-_FLOAT_MAX if lo is None else lo, le=_FLOAT_MAX if hi is None else hi)]


def positive(hi: float | None = None) -> Any:
    """A finite float above 0 (and at most hi)."""
    return Annotated[float, Meta(gt=0.0, le=_FLOAT_MAX if hi is None else hi)]


def integer(lo: int | None = None, hi: int | None = None) -> Any:
    """An int in [lo, hi], and one msgpack can carry."""
    return Annotated[int, Meta(ge=INT_MIN if lo is None else lo, le=INT_MAX if hi is None else hi)]


def text(max_len: int = MAX_STR_LEN) -> Any:
    return Annotated[str, Meta(max_length=max_len)]


def blob(max_len: int = MAX_BYTES_LEN) -> Any:
    return Annotated[bytes, Meta(max_length=max_len)]


def listing(item: Any, max_items: int = MAX_ITEMS) -> Any:
    return Annotated[list[item], Meta(max_length=max_items)]


def mapping(max_bytes: int = MAX_MAP_BYTES) -> Any:
    """A map with string keys, at most `max_bytes` encoded and MAX_MAP_DEPTH deep (check_maps)."""
    return Annotated[dict[str, Any], Meta(max_length=max_bytes, extra={"max_bytes": max_bytes})]


Str = text()
Finite = real()
Int = integer()
# A time asked about (a query's, not a report's): 1900-01-01 to 2200-01-01 UTC, unix seconds.  Beyond,
# astronomy's time scales have no data and a float's second is coarse; services bound their own
# window tighter (the ephemeris: years around its clock).
TIME_MIN_S, TIME_MAX_S = -2208988800.0, 7258118400.0
UnixTime = real(TIME_MIN_S, TIME_MAX_S)
# What a service answers a time about: within this of its own clock (an observation plans and replays
# years, not centuries; a time far out is a mistake or an attack, and its grid alone would cost minutes).
QUERY_WINDOW_YEARS = 10
QUERY_WINDOW_S = QUERY_WINDOW_YEARS * 365.25 * 86400.0


# --------------------------------------------------------------------------- the checks msgspec has not

def _max_bytes(hint: Any) -> int | None:
    """The max_bytes a type declares, looking through `| None` and list[...]."""
    if typing.get_origin(hint) is Annotated:
        for meta in hint.__metadata__:
            if isinstance(meta, Meta) and meta.extra and "max_bytes" in meta.extra:
                return meta.extra["max_bytes"]
        hint = typing.get_args(hint)[0]
    if typing.get_origin(hint) in (typing.Union, types.UnionType, list):
        return next((m for m in map(_max_bytes, typing.get_args(hint)) if m), None)
    return None


@functools.lru_cache(maxsize=None)
def map_fields(cls: type) -> tuple[tuple[str, int], ...]:
    """(name, max_bytes) of a Struct's or dataclass's map fields, worked out once per class."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return tuple((name, limit) for name in _field_names(cls) if (limit := _max_bytes(hints[name])))


def _field_names(cls: type) -> tuple[str, ...]:
    if dataclasses.is_dataclass(cls):
        return tuple(f.name for f in dataclasses.fields(cls))
    return cls.__struct_fields__


def check_maps(obj: Any, where: str) -> None:
    """Check every map field of a Struct against its size and depth (SchemaError naming it)."""
    for name, limit in map_fields(type(obj)):
        value = getattr(obj, name)
        for item in value if isinstance(value, list) else (value,):
            if item is not None:
                _map_size(f"{where}: field {name!r}", item, limit)


def _map_size(where: str, value: dict, limit: int) -> None:
    """Raise SchemaError if a map takes more than `limit` bytes encoded (counted as msgpack would,
    about), nests deeper than MAX_MAP_DEPTH, or has a key that is not a string.  Stops counting as
    soon as it is over, so a huge map costs no more than a small one."""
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


# --------------------------------------------------------------------------- error texts

_AT = re.compile(r"^(?P<what>.*?)(?: - at `(?P<key>key` in `)?\$(?P<path>[^`]*)`)?$", re.S)
_BOUND = re.compile(r"^Expected `(float|int)` [<>]=? ")
_LENGTH = re.compile(r"^Expected `(str|bytes|array|object)` of length <= (\d+)")
_TYPE = re.compile(r"^Expected `([a-z |]+)`, got `")
_MISSING = re.compile(r"^Object missing required field `([^`]*)`")
_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bytes": "bytes", "object": "a map",
          "array": "a list", "bool": "true or false", "null": "nil"}
_NOTHING = object()


def error_text(exc: msgspec.ValidationError, cls: type, where: str, data: Any = None) -> str:
    """msgspec's error in this project's words: `<where>: field 'x_deg' = 400.0 is out of range
    [-360.0, 360.0]`, naming the limit and quoting a short piece of the value (`data`: what was
    converted); at most ~300 characters, as an unknown key may be a megabyte long."""
    path, phrase = explain(exc, cls, data)
    if path.startswith("missing "):
        return _clip(f"{where}: missing field {path[8:]!r}", 300)
    return _clip(f"{where}: field {path!r}{phrase}" if path else f"{where}{phrase}", 300)


def explain(exc: msgspec.ValidationError, cls: type, data: Any) -> tuple[str, str]:
    """(the field's path, "rotctld.port" or "times[3]"; what is wrong, " = 0 is out of range [1, 65535]")
    of msgspec's error; for a missing field, ("missing <name>", "")."""
    match = _AT.match(str(exc))
    what, path = match["what"], (match["path"] or "").lstrip(".")
    if missing := _MISSING.match(what):
        return f"missing {'.'.join(filter(None, (path, missing[1])))}", ""
    if match["key"]:
        return path, " has a key that is not a string"
    return path, _phrase(what, _value_at(data, path), _meta_at(cls, path))


def _phrase(what: str, value: Any, meta: dict) -> str:
    """What is wrong with a value, from msgspec's words for it and the field's limits."""
    if value is _NOTHING:
        return f": {what[:1].lower()}{what[1:]}"
    if isinstance(value, float) and not math.isfinite(value):
        return f" must be a finite number, got {value!r}"
    if isinstance(value, int) and not isinstance(value, bool) and not INT_MIN <= value <= INT_MAX:
        return f" = {_show(value)} is not a 64-bit integer"
    if _BOUND.match(what):
        if meta.get("gt") == 0 and meta.get("le", _FLOAT_MAX) == _FLOAT_MAX:
            return f" must be positive, got {_show(value)}"
        lo, hi = (None if b is None or abs(b) in (_FLOAT_MAX, -INT_MIN, INT_MAX) else b
                  for b in (meta.get("ge", meta.get("gt")), meta.get("le", meta.get("lt"))))
        return f" = {_show(value)} is out of range {'(' if 'gt' in meta else '['}{lo}, {hi}{')' if 'lt' in meta else ']'}"
    if length := _LENGTH.match(what):
        kind, limit = length[1], length[2]
        return {"str": f" is {len(value)} characters long; the limit is {limit}",
                "bytes": f" is {len(value)} bytes long; the limit is {limit} bytes",
                "array": f" has {len(value)} items; the limit is {limit}",
                "object": f" has {len(value)} entries; the limit is {limit}"}[kind]
    if kind := _TYPE.match(what):
        wanted = " or ".join(_WORDS.get(w, w) for w in kind[1].split(" | "))
        shown = _show(value)
        return f" must be {wanted}, got {shown if shown.startswith('a ') else f'{type(value).__name__} {shown}'}"
    if what.startswith("Invalid enum value"):
        return f" = {_show(value)} is not one of {', '.join(map(repr, meta.get('choices', ())))}"
    return f": {what[:1].lower()}{what[1:]}"  # a section's or message's own check, ...


def check_fields(obj: Any) -> None:
    """Check a frozen dataclass's own fields against their declared types, for records built in code
    and from maps alike (an env config, a codec), and keep what msgspec made of each (an int given
    for a float becomes one, a list given for a tuple a tuple).  Fields that are records themselves
    are left to their own checks.  SchemaError (a ValueError) names the field and the limit."""
    for name, hint in _own_hints(type(obj)):
        value = getattr(obj, name)
        if type(value).__module__ == "numpy" and hasattr(value, "item"):  # a numpy scalar: its Python number
            value = value.item()
        try:
            converted = msgspec.convert(value, hint, builtin_types=(bytes, bytearray))
        except msgspec.ValidationError as exc:
            what = _AT.match(str(exc))["what"]
            raise SchemaError(f"{name}{_phrase(what, value, _meta_of(hint))}") from None
        if converted is not getattr(obj, name):
            object.__setattr__(obj, name, converted)


@functools.lru_cache(maxsize=None)
def _own_hints(cls: type) -> tuple[tuple[str, Any], ...]:
    hints = typing.get_type_hints(cls, include_extras=True)
    return tuple((f.name, hints[f.name]) for f in dataclasses.fields(cls)
                 if not dataclasses.is_dataclass(_strip(hints[f.name], keep_annotated=False)))


def _value_at(data: Any, path: str) -> Any:
    """The value at a field path ("times[3]", "rotctld.port") of what was decoded, or _NOTHING."""
    if data is None or not path:
        return _NOTHING
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        try:
            data = data[int(index)] if index else data[name]
        except (KeyError, IndexError, TypeError):
            return _NOTHING
    return data


def _meta_at(cls: type, path: str) -> dict:
    """The limits (ge, le, choices) declared for the field at a path ("rotctld.port", "times[3]")
    of a Struct or dataclass; {} where there is none."""
    hint: Any = cls
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        hint = _strip(hint, keep_annotated=False)
        if index:
            if typing.get_origin(hint) is not list:
                return {}
            hint = typing.get_args(hint)[0]
            continue
        record = dataclasses.is_dataclass(hint) or isinstance(hint, type) and issubclass(hint, msgspec.Struct)
        hints = typing.get_type_hints(hint, include_extras=True) if record else {}
        if name not in hints:
            return {}
        hint = hints[name]
    return _meta_of(hint)


def _meta_of(hint: Any) -> dict:
    """The limits (ge, gt, le, lt, choices) a type declares, looking through `| None`."""
    hint = _strip(hint, keep_annotated=True)
    out: dict = {}
    if typing.get_origin(hint) is Annotated:
        for meta in hint.__metadata__:
            if isinstance(meta, Meta):
                out.update({k: getattr(meta, k) for k in ("ge", "gt", "le", "lt") if getattr(meta, k) is not None})
        hint = typing.get_args(hint)[0]
    if choices := _choices(hint):
        out["choices"] = choices
    return out


def _choices(tp: Any) -> tuple:
    """The values a Literal or a string Enum allows; () for any other type."""
    if typing.get_origin(tp) is Literal:
        return typing.get_args(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tuple(member.value for member in tp)
    return ()


def limits(cls: type, name: str) -> dict:
    """A field's declared limits: {"ge": ..., "le": ..., "choices": ...}, those it has."""
    return _meta_at(cls, name)


def _strip(hint: Any, keep_annotated: bool) -> Any:
    """A type without `| None` around it, and without Annotated unless keep_annotated."""
    while True:
        origin = typing.get_origin(hint)
        if origin is Annotated and not keep_annotated:
            hint = typing.get_args(hint)[0]
        elif origin in (typing.Union, types.UnionType):
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        else:
            return hint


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
