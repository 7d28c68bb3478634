"""A field's declaration and its check, for messages (shared/protocol/schema.py), the configuration
(shared/config.py) and scenarios alike: spec() declares a dataclass field's range, allowed values,
default and size limits, and _check_value checks a value against its declared type and spec,
raising a SchemaError whose text names the field and the limit (quoting at most a short piece of
the value).  Every string, bytes, list and map field is bounded, so that a hostile value cannot
make a service hold, repeat or walk an unbounded one."""

from __future__ import annotations

import dataclasses
import functools
import heapq
import math
import types
import typing
from typing import Any

import msgpack

# A field's size limits, where its spec() names none (docs/PROTOCOL.md section 2).
MAX_STR_LEN = 256                     # a str field without its own max_len (characters)
MAX_BYTES_LEN = 64 * 1024             # a bytes field without its own max_len (bytes)
MAX_ITEMS = 1024                      # a list field without its own max_items
MAX_MAP_BYTES = 16 * 1024             # a map field without its own max_bytes (about its msgpack size)
MAX_MAP_DEPTH = 32                    # maps and lists nested inside a map field
INT_MIN, INT_MAX = -(2 ** 63), 2 ** 64 - 1  # the integers msgpack carries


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
