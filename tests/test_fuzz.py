"""Fuzzing every request handler of the real services on the in-memory bus (no network).

Hypothesis builds requests from the message dataclasses and their specs (shared/protocol/messages.py):
valid values, the boundaries lo/hi, just outside them, NaN and infinities, empty, longest and
too-long strings, wrong types, nil, nested junk in maps; then unknown, missing and non-map
bodies, every kind of broken envelope (version, type, src, seq, t, missing and extra fields),
other messages' bodies, random bytes and msgpack of random structures.  They are sent to the
services as a client would send them (services/memory.py), and these properties are checked:

- every request gets exactly one answer: a typed answer for a valid request, else a rejected
  `reply` with a reason (never an `internal error`);
- a payload the schema refuses (shared.protocol.schema.decode, the subject's types) is refused with
  the schema's reason (naming the field, or the envelope), before any handler runs;
- valid requests get the answer their service's own code computes (an oracle per handler:
  the mount's limits, the scenario loader, the ephemeris core, the registry);
- the dish never moves on a rejected command: the sim's `moves` and the mount's commanded
  position, state and command id are what they were before (read over the bus);
- no service dies: each one's state queryable answers after every batch, and its threads run.

One hypothesis example is a batch of requests: drawn base requests and the payloads made
from them (each field replaced by each of its bad values, each envelope fault, ...).  Requests
the schema refuses are sent together, the others one at a time with their checks in between.
Three bases are drawn per example and every bad value is tried in each (the drawing costs more
than the sending).
`CASES` counts the requests each handler saw; `test_every_handler_saw_enough_cases` (the last
test) requires MIN_CASES of each: every request of the subject registry (shared/protocol/subjects.py) and
each wildcard queryable's unknown verbs (the state queryable, one handler every service serves,
counts once).  The services start once per module, in five stacks on five hubs, so that what one handler
legitimately changes (a load resets the sim, a goto moves it) does not reach another's checks.

The bugs the fuzzing found have a test each at the end, on its exact payload.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, Callable

import msgpack
import msgspec
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from conftest import ROOT, SITE, Collector, MemoryStack, scenario_file
from ephemeris_svc.service import Ephemeris
from mount_svc.safety import Rejected, check_position, resolve_target
from sdr_svc.recording import SESSION_NAME, RecordingError, recording_paths
from shared.physics.mount_geometry import geometry_of
from shared.protocol import messages as M
from shared import fields
from shared.protocol import schema
from shared.config import MountConfig, ReceiverConfig, SimConfig, SiteConfig
from shared.protocol.keys import Keys
from shared.protocol.policies import CLASSICAL, NAMES
from shared.scenario import AgentConfig, ScenarioMeta, from_dict, load_scenario
from shared.protocol.schema import MESSAGES, SCHEMA_VERSION, SchemaError, decode
from shared.protocol.subjects import SUBJECTS, check_size, subject_for
from trainer_svc.registry import ModelRegistry

pytestmark = pytest.mark.slow  # the fuzzer: a minute and more of hypothesis cases through the services

LOGIN = "fuzz"  # the login every command here is signed with (by/fuzz), as a bus signs its own


@dataclasses.dataclass(frozen=True)
class _SignedKeys(Keys):
    """Keys whose commands are signed by LOGIN: the raw requests below are sent as a bus sends them."""

    def cmd(self, service: str, verb: str, by: str | None = LOGIN) -> str:
        return super().cmd(service, verb, by)


KEYS = _SignedKeys(SITE)
SRC = "cli/fuzz"
TIMEOUT = 10.0
MIN_CASES = 10_000

CASES: collections.Counter = collections.Counter()  # handler -> requests sent to it
REJECTED_MOUNT = [0]  # rejected mount commands whose effect on the dish was checked
MOVED_ON_REJECTION = [0]  # checks of those that found the dish moved or the mount's commanded state changed

# Reproducible (derandomize: the same examples on every run and machine), quiet, no example database.
FUZZ = settings(deadline=None, database=None, derandomize=True, print_blob=False,
                suppress_health_check=list(HealthCheck), phases=(Phase.explicit, Phase.generate, Phase.shrink))


def fuzz(examples: int):
    """The suite's settings with this many examples for one handler's test.  An example is a batch
    of 120 to 420 requests; each test's count is set so that its handler gets ~11,000 of them."""
    return settings(FUZZ, max_examples=examples)


# =============================================================== the message model

@dataclasses.dataclass(frozen=True)
class Field:
    """A field as declared (shared/fields.py types): its plain type (float, int, str, bytes, bool,
    dict, list[...] of those, or a record), whether nil is allowed, whether it must be given, and
    its limits: lo, hi, choices, finite, max_len, max_items, max_bytes (those it has)."""

    name: str
    tp: Any
    optional: bool
    required: bool
    meta: dict

    def limit(self) -> int:
        m = self.meta
        if typing.get_origin(self.tp) is list:
            return m.get("max_items") or fields.MAX_ITEMS
        if self.tp is dict:
            return m.get("max_bytes") or fields.MAX_MAP_BYTES
        if self.tp is bytes:
            return m.get("max_len") or fields.MAX_BYTES_LEN
        return m.get("max_len") or fields.MAX_STR_LEN


def fields_of(cls) -> list[Field]:
    """The fields of a message Struct or a config dataclass, as declared."""
    hints = typing.get_type_hints(cls, include_extras=True)
    if dataclasses.is_dataclass(cls):
        required = {f.name: f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                    for f in dataclasses.fields(cls)}
    else:
        required = {f.name: f.required for f in msgspec.structs.fields(cls)}
    out = []
    for name in required:
        hint = hints[name]
        optional = typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)
        tp, meta = _plain(fields._strip(hint, keep_annotated=True))
        if typing.get_origin(tp) is list:
            item, item_meta = _plain(fields._strip(typing.get_args(tp)[0], keep_annotated=True))
            meta = {**item_meta, "max_items": meta.pop("max_len", fields.MAX_ITEMS), **meta}
            tp = list[item]
        out.append(Field(name, tp, optional, required[name], meta))
    return out


class Record:
    """The plain type of a field that holds a typed record (a Struct, or a tagged union of them:
    a reply's `data`, trainer.jobs' entries): its fuzzing draws nil or no entries as valid values."""


def _is_record(tp: Any) -> bool:
    args = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
    return all(isinstance(a, type) and issubclass(a, msgspec.Struct) for a in args if a is not type(None))


def _plain(hint: Any) -> tuple[Any, dict]:
    """(plain type, limits) of an Annotated type."""
    metas = [m for m in getattr(hint, "__metadata__", ()) if isinstance(m, msgspec.Meta)]
    tp = typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint
    meta: dict = {}
    for m in metas:
        if m.max_length is not None:
            meta["max_len"] = m.max_length
        if m.extra and "max_bytes" in m.extra:
            meta["max_bytes"] = m.extra["max_bytes"]
            meta.pop("max_len", None)
        for key, bound in (("lo", m.ge), ("hi", m.le)):
            if bound is not None and abs(bound) not in (sys.float_info.max, -fields.INT_MIN, fields.INT_MAX):
                meta[key] = bound
    if choices := fields._choices(tp):
        meta["choices"], tp = choices, str
    if _is_record(tp):
        tp = Record
    if typing.get_origin(tp) is dict:
        tp = dict
    if tp is float:
        meta["finite"] = any(m.ge is not None for m in metas)
    return tp, meta


FIELDS = {cls: fields_of(cls) for cls in MESSAGES.values()}
ALL_TYPES = sorted(MESSAGES.values(), key=lambda c: c.TYPE)
INT_MIN, INT_MAX = fields.INT_MIN, fields.INT_MAX  # what msgpack carries

leaf = (st.none() | st.booleans() | st.integers(INT_MIN, INT_MAX) | st.floats() | st.text(max_size=12)
        | st.binary(max_size=12))
# Nested junk, three levels at most (st.recursive is several times slower to draw; the deeply
# nested maps are among each map field's invalid_values).
inner = leaf | st.lists(leaf, max_size=3)
JUNK = leaf | st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
# Raw msgpack junk: also non-string keys, which the unpacker itself refuses.
RAW_JUNK = st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6) | st.binary(max_size=4) | st.integers(0, 9),
                                                         inner, max_size=5)
HUGE_STR = "x" * 1_000_000
MANY_KEYS = {f"k{i}": i for i in range(20_000)}  # over every map's limit (a state's 256 KiB too)


def _bounds(f: Field) -> tuple[Any, Any]:
    return f.meta.get("lo"), f.meta.get("hi")


def rarely(draw, one_in: int) -> bool:
    """True about once in `one_in` draws (not at an end of the range, which hypothesis favours)."""
    return draw(st.integers(0, one_in - 1)) == one_in // 2


def valid_value(f: Field, tp: Any = None) -> st.SearchStrategy:
    """Values the schema accepts for a field (boundaries included)."""
    tp = f.tp if tp is None else tp
    meta = f.meta
    if typing.get_origin(tp) is list:
        if typing.get_args(tp)[0] is Record:
            return st.just([])
        return st.lists(valid_value(f, typing.get_args(tp)[0]), max_size=6)
    if tp is dict:
        return st.dictionaries(st.text(max_size=8), JUNK, max_size=4)
    if tp is bool:
        return st.booleans()
    if tp in (int, float):
        lo, hi = _bounds(f)
        if tp is int:
            lo_, hi_ = INT_MIN if lo is None else int(lo), INT_MAX if hi is None else int(hi)
            return st.integers(lo_, hi_) | st.sampled_from([lo_, hi_])
        if lo is None and hi is None:
            finite = meta.get("finite", True)
            return st.floats(allow_nan=not finite, allow_infinity=not finite) | st.integers(-(2 ** 53), 2 ** 53)
        lo_, hi_ = (-1e308 if lo is None else float(lo)), (1e308 if hi is None else float(hi))
        edges = [lo_, hi_, math.nextafter(lo_, math.inf), math.nextafter(hi_, -math.inf)]
        return st.floats(lo_, hi_) | st.sampled_from(edges)
    if tp is str:
        if meta.get("choices"):
            return st.sampled_from(meta["choices"])
        longest = f.limit()
        return st.text(max_size=16) | st.just("é" * longest) if longest <= 70_000 else st.text(max_size=16)
    if tp is bytes:
        return st.binary(max_size=32)
    if tp is Record:
        return st.nothing()  # nil, where the field takes it (VALID adds it)
    return JUNK


def invalid_values(f: Field) -> list:
    """Values the schema must refuse for a field (a deterministic list: types, ranges, lengths)."""
    tp, meta, limit = f.tp, f.meta, f.limit()
    out: list = [] if f.optional else [None]
    if typing.get_origin(tp) is list:
        item = typing.get_args(tp)[0]
        out += [1.0, "list", {"a": 1}, True, b""]
        out += [["x"]] if item is not str else [[1]]
        lo, hi = _bounds(f)
        if item in (int, float) and hi is not None:
            out.append([hi * 2 + 1])
        if item in (int, float) and meta.get("finite", True):
            out.append([math.nan])
        if limit < 5000:
            out.append([False if item is bool else 0] * (limit + 1))
    elif tp is dict:
        deep: Any = 1
        for _ in range(fields.MAX_MAP_DEPTH + 2):
            deep = {"a": deep}
        out += [[], "map", 0, True, b"", [["a", 1]], {b"key": 1}, {"a": {b"key": 1}}, deep,
                {"k": "x" * limit}, {"k": ["x" * 60] * (limit // 60)}]
    elif tp is bool:
        out += [0, 1, 1.0, "true", b"", [], {}]
    elif tp in (int, float):
        out += [True, False, "1.0", b"1", [1.0], {"a": 1}]
        lo, hi = _bounds(f)
        if tp is int:
            out += [1.5, -0.5, 2.0, 2 ** 63]  # an integral float is not an integer; nor is what int64 cannot hold
            if lo is not None and lo > INT_MIN:
                out += [int(lo) - 1, INT_MIN]
            if hi is not None and hi < INT_MAX:
                out += [int(hi) + 1, INT_MAX]
        else:
            if lo is not None:
                out += [math.nextafter(float(lo), -math.inf), float(lo) - 1.0, -1e308]
            if hi is not None:
                out += [math.nextafter(float(hi), math.inf), float(hi) + 1.0, 1e308]
        if meta.get("finite", True):
            out += [math.nan, math.inf, -math.inf]
    elif tp is str:
        out += [0, 1.5, True, b"x", ["a"], {"a": "b"}]
        if limit < 100_000:
            out += ["x" * (limit + 1), "é" * (limit + 1)]
        if meta.get("choices"):
            out += [v for v in ("NOPE", meta["choices"][0].lower() + "x", "") if v not in meta["choices"]]
    elif tp is Record:
        out += [1, "record", True, [1], {}, {"kind": "nope"}, {"unknown": 1}]
    elif tp is bytes:
        out += ["bytes", 0, [1], {"a": 1}, True]
        if limit < 100_000:
            out.append(b"\0" * (limit + 1))
    return out


def huge_values(f: Field) -> list:
    """One over-limit value for each field whose limit is large (drawn rarely: they are slow)."""
    tp, limit = f.tp, f.limit()
    if typing.get_origin(tp) is list:
        return [[0.0] * (limit + 1)] if limit >= 5000 else [[0.0] * 200_000]
    if tp is str:
        return [HUGE_STR] if limit < len(HUGE_STR) else ["x" * (limit + 1)]
    if tp is bytes:
        return [b"\0" * (limit + 1)] if limit <= schema.MAX_PAYLOAD_BYTES // 2 else []
    if tp is dict:
        return [{"k": HUGE_STR}, MANY_KEYS]
    return []


INVALID = {cls: {f.name: invalid_values(f) for f in fs} for cls, fs in FIELDS.items()}
HUGE = {cls: [(f.name, v) for f in fs for v in huge_values(f)] for cls, fs in FIELDS.items()}


# Each field's strategy, built once (building strategies costs more than drawing from them).
VALID = {cls: {f.name: (st.none() | valid_value(f)) if f.optional else valid_value(f) for f in fs}
         for cls, fs in FIELDS.items()}


@st.composite
def valid_body(draw, cls, overrides: dict | None = None) -> dict:
    """A body the schema accepts for its fields (the message's check() may still refuse it)."""
    overrides = overrides or {}
    body = {}
    for f in FIELDS[cls]:
        if f.name in overrides:
            body[f.name] = draw(overrides[f.name])
        elif f.required or draw(st.booleans()):
            body[f.name] = draw(VALID[cls][f.name])
    return body


def env(mtype: Any, body: Any, **changes) -> dict:
    obj = {"v": SCHEMA_VERSION, "type": mtype, "t": 1.0, "src": SRC, "seq": 1, "body": body}
    obj.update(changes)
    return obj


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


_DROP = object()
ENVELOPE_FAULTS: list[dict] = [
    *({"v": v} for v in (0, SCHEMA_VERSION - 1, SCHEMA_VERSION + 1, True, str(SCHEMA_VERSION), None, float(SCHEMA_VERSION), -1)),
    *({"type": v} for v in ("nope.type", "", 5, None, "x" * 300, b"mount.goto")),
    *({"src": v} for v in ("x" * (schema.MAX_SRC_LEN + 1), HUGE_STR[:100_000], 5, None, b"cli/x", ["a"])),
    *({"seq": v} for v in ("1", True, 1.5, None, [1])),
    *({"t": v} for v in (math.nan, math.inf, -math.inf, "now", True, None, {})),
    *({k: _DROP} for k in ("v", "type", "t", "src", "seq", "body")),
    {"extra": 1}, {"body ": {}}, {**{f"x{i}": i for i in range(50)}},
]
ENVELOPE_EDGES: list[dict] = [  # valid envelopes at their edges
    {"src": "x" * schema.MAX_SRC_LEN}, {"src": ""}, {"seq": -1}, {"seq": INT_MAX}, {"t": -1e308}, {"t": INT_MAX},
]


def faulty_envelope(obj: dict, fault: dict) -> dict:
    out = dict(obj)
    for k, v in fault.items():
        if v is _DROP:
            out.pop(k, None)
        else:
            out[k] = v
    return out


@st.composite
def requests(draw, cls, *, optional: bool = False, overrides: dict | None = None, variants=None,
             huge_every: int = 4) -> list[tuple[bytes | None, str | None]]:
    """One batch of requests for a key taking `cls` (None: a key that takes no payload): the drawn
    base request and everything made from it, as (payload or None, why).  `why` is a piece of the
    schema's reason for a payload made to be refused (the field it breaks, `envelope`, ...), and
    None for one that must be judged (the base, the edges, other messages, junk, the variants)."""
    body_cls = cls or draw(st.sampled_from(ALL_TYPES))
    bases = [draw(valid_body(body_cls, overrides if cls else None)) for _ in range(3)]
    base = bases[0]
    mtype = body_cls.TYPE
    ok = env(mtype, base)
    whole = pack(ok)
    out: list = [(whole, None)] + [(pack(env(mtype, b)), None) for b in bases[1:]]
    if optional or cls is None:
        out.append((None, None))
    # each field, at each of its bad values, in each base; a drawn junk value in each field
    for name, bad in INVALID[body_cls].items():
        out += [(pack(env(mtype, {**b, name: v})), f"field '{name}") for v in bad for b in bases]
    names = [f.name for f in FIELDS[body_cls]]
    junk = draw(JUNK)
    out += [(pack(env(mtype, {**base, name: junk})), None) for name in names]
    # body: an unknown field, each required field missing, not a map
    unknown = draw(st.text(min_size=1, max_size=10).filter(lambda k: k not in names))
    out.append((pack(env(mtype, {**base, unknown: junk})), "unknown field"))
    out += [(pack(env(mtype, {k: v for k, v in base.items() if k != f.name})), f"missing field '{f.name}'")
            for f in FIELDS[body_cls] if f.required]
    out += [(pack(env(mtype, b)), "body must be a map") for b in ([], "body", None, 5, [base])]
    # the envelope's faults and edges
    out += [(pack(faulty_envelope(env(mtype, b), fault)), "envelope") for fault in ENVELOPE_FAULTS for b in bases]
    out += [(pack(faulty_envelope(ok, draw(st.sampled_from(ENVELOPE_EDGES)))), None) for _ in range(2)]
    # another message's body, with its own type and with this one's
    other = draw(st.sampled_from(ALL_TYPES))
    other_body = draw(valid_body(other))
    out += [(pack(env(other.TYPE, other_body)), None), (pack(env(mtype, other_body)), None)]
    # raw junk: bytes, msgpack of random structures, a cut payload
    out.append((draw(st.binary(max_size=64)), None))
    out.append((pack(draw(RAW_JUNK)), None))
    out.append((whole[:draw(st.integers(0, len(whole) - 1))], "msgpack"))
    # rarely, one huge value (a megabyte string, a list over its limit, ...)
    if HUGE[body_cls] and rarely(draw, huge_every):
        name, value = draw(st.sampled_from(HUGE[body_cls]))
        out.append((pack(env(mtype, {**base, name: value})), f"field '{name}"))
    # the service's own valid space: semantic variants (a handler's strategy)
    if variants is not None:
        out += [(pack(env(mtype, b)), None) for b in draw(variants)]
    return out


# =============================================================== talking to the services

def answer(transport, key: str, payload: bytes | None):
    """The one answer to a request (a failure if there is none, an error reply or more than one)."""
    return one_answer(key, payload, transport.get(key, payload, TIMEOUT))


def one_answer(key: str, payload, items):
    items = list(items)
    assert len(items) == 1, f"{key} <- {_show(payload)}: {len(items)} answers, expected exactly one"
    item = items[0]
    assert item[0] is not None, f"{key} <- {_show(payload)}: an error reply, not an answer: {item[1]!r}"
    try:
        _, msg = decode(item[0])
    except SchemaError as exc:
        raise AssertionError(f"{key} <- {_show(payload)}: the answer does not decode: {exc}") from None
    return msg


def _show(payload) -> str:
    if payload is None:
        return "no payload"
    text = repr(payload)
    return text if len(text) < 300 else f"{text[:300]}... ({len(payload)} bytes)"


def too_big(key: str, payload: bytes) -> bool:
    try:
        check_size(key, len(payload))
    except SchemaError:
        return True
    return False


def expect(key: str, payload: bytes | None):
    """What the bus makes of a request before any handler (the schema's and the subject's word):
    the message (None: no payload), or the SchemaError refusing it."""
    try:
        msg = None if payload is None else decode(payload)[1]
        # A payload the schema and the subject take is never over the subject's size bound (else the
        # bound is wrong and refuses valid requests).
        subject = subject_for(key)
        assert msg is None or subject is None or not subject.accepts(msg) or not too_big(key, payload), \
            f"{key}: a valid {msg.TYPE} of {len(payload)} bytes is over the subject's bound {subject.max_bytes}"
    except SchemaError:
        pass
    try:
        if payload is not None:
            check_size(key, len(payload))
        msg = None if payload is None else decode(payload)[1]
        subject = subject_for(key)
        if subject is not None:
            subject.check_request(msg, key)
        return msg
    except SchemaError as exc:
        return exc


def assert_rejected(msg, where: str, because: str | None = None) -> M.Reply:
    assert isinstance(msg, M.Reply), f"{where}: expected a rejected reply, got {msg!r:.300}"
    assert not msg.accepted, f"{where}: accepted: {msg!r:.300}"
    assert msg.reason.strip(), f"{where}: rejected with no reason"
    assert not msg.reason.startswith("internal error"), f"{where}: {msg.reason:.500}"
    if because is not None:
        assert because in msg.reason, f"{where}: reason {msg.reason!r:.300}, expected {because!r:.300}"
    return msg


def state_of(transport, service: str) -> dict:
    st_ = answer(transport, KEYS.state(service), None)
    assert isinstance(st_, M.ServiceState) and st_.service == service, st_
    return st_.state


@dataclasses.dataclass
class Handler:
    """One request handler under fuzz: its key, how to judge a valid request's answer, and what
    must not change when a request is refused."""

    label: str
    key: str
    stack: "Stack"
    on_valid: Callable[["Handler", Any, Any, Any], None]  # (self, request msg or None, answer, before)
    observe: Callable[[], Any] = lambda: None
    refuse_all: bool = False  # an unknown verb: every request is refused
    service: str = ""

    @property
    def t(self):
        return self.stack.t

    def run(self, batch: list[tuple[bytes | None, str | None]]) -> None:
        CASES[self.label] += len(batch)
        bad, good = [], []
        for p, why in batch:
            if why is not None and p is not None and too_big(self.key, p):
                why = "takes at most"  # the bus refuses it on its size before any field's reason
            if why is None:  # judged here as the bus will: the schema's reason, or the message
                why = expect(self.key, p)
                if not isinstance(why, SchemaError):
                    good.append((p, why))
                    continue
                why = str(why)
            bad.append((p, None if self.refuse_all else why))
        if self.refuse_all:
            bad, good = bad + [(p, None) for p, _ in good], []
        # Refused by the schema (or an unknown verb): sent together, then checked together.
        before = self.observe()
        gets = [(p, why, self.t.get(self.key, p, TIMEOUT)) for p, why in bad]
        for p, why, items in gets:
            msg = one_answer(self.key, p, items)
            if not (isinstance(msg, M.Reply) and not msg.accepted and msg.reason and (why is None or why in msg.reason)
                    and not msg.reason.startswith("internal error")):
                assert_rejected(msg, f"{self.key} <- {_show(p)}", why)
        self._unchanged(before, len(bad), "refused payloads")
        # Valid for the schema: one at a time, each answer judged by the handler's oracle.
        for p, m in good:
            before = self.observe()
            self.on_valid(self, m, answer(self.t, self.key, p), before)
        state_of(self.t, self.service)  # the service still answers

    def _unchanged(self, before, n: int, what: str) -> None:
        if not n or before is None:
            return
        after = self.observe()
        if self.stack.name == "mount":
            REJECTED_MOUNT[0] += n
            MOVED_ON_REJECTION[0] += before != after
        assert after == before, f"{self.key}: {what} changed {before} -> {after}"


class Stack:
    def __init__(self, name: str, memory: MemoryStack):
        self.name = name
        self.memory = memory
        self.t = memory.transport()

    def alive(self) -> None:
        """Every service answers on its state queryable and its threads still run."""
        for name, running in self.memory.running.items():
            state_of(self.t, name)
            assert running.runtime.worker._thread.is_alive(), f"{name}: its worker died"
            core = running.core
            for attr in ("motion",):
                w = getattr(core, attr, None) or getattr(getattr(core, "core", None), attr, None)
                if w is not None and hasattr(w, "_thread"):
                    assert w._thread.is_alive(), f"{name}: its {attr} worker died"
            ticker = getattr(core, "_ticker", None)
            if ticker is not None:
                assert ticker.is_alive(), f"{name}: its watchdog ticker died"


# =============================================================== the stacks

FIXED_TARGET = {"kind": "fixed", "az_deg": 125.0, "el_deg": 63.0, "name": "fixed"}


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    return {"fixed": scenario_file(d, target=FIXED_TARGET), "sessions": d / "sessions"}


@pytest.fixture(scope="module")
def mount_stack(paths):
    """The mount with the sim as its hardware, alone on its hub: nothing else moves the dish."""
    m = MemoryStack()
    m.service("sim", "--speed", "0")
    m.service("mount")
    stack = Stack("mount", m)
    stack.states = Collector(stack.t, KEYS.tm("mount", "state"))
    yield stack
    stack.states.close()
    m.close()


@pytest.fixture(scope="module")
def sim_stack(paths):
    """The sim alone (its loads, hardware links and truth), on a fixed target, unpaced."""
    m = MemoryStack()
    m.service("sim", "--speed", "0", "--scenario", str(paths["fixed"]))
    yield Stack("sim", m)
    m.close()


def _stack(name: str, *services: tuple[str, ...]):
    m = MemoryStack()
    for argv in services:
        m.service(*argv)
    stack = Stack(name, m)
    yield stack
    m.close()


# One hub each (the in-memory router matches every request against every queryable of its hub).
@pytest.fixture(scope="module")
def sdr_stack(paths):
    """The SDR with a sim (fixed target, unpaced) as its receiver."""
    yield from _stack("sdr", ("sim", "--speed", "0", "--scenario", str(paths["fixed"])), ("sdr",))


@pytest.fixture(scope="module")
def eph_stack():
    yield from _stack("ephemeris", ("ephemeris",))


@pytest.fixture(scope="module")
def agent_stack(paths):
    """The agent with the trainer (its model registry)."""
    yield from _stack("agent", ("trainer",), ("agent", "--sessions", str(paths["sessions"])))


# =============================================================== the mount

MOUNT = MountConfig()
MOUNT_SITE = SiteConfig(name=SITE)


def mount_observe(stack: Stack):
    def observe():
        mount = state_of(stack.t, "mount")
        moves = state_of(stack.t, "sim")["moves"]
        return (moves, mount["commanded_x_deg"], mount["commanded_y_deg"], mount["state"], mount["cmd_id"],
                mount["commander"], mount["tracking"])
    return observe


def mount_settle(h: Handler, cmd_id: int) -> None:
    """Wait for an accepted motion to end, then stop (from SRC): the dish at rest, nobody tracking."""
    states = h.stack.states
    states.wait_for(lambda m: m.cmd_id == cmd_id and m.arrived, timeout=10.0, what=f"the arrival of {cmd_id}")
    with states._cond:
        states.items.clear()
    stop = answer(h.t, KEYS.cmd("mount", "stop"), pack(env("command", {"commander": SRC})))
    assert isinstance(stop, M.Reply) and stop.accepted, stop
    assert not state_of(h.t, "mount")["tracking"]


def mount_on_valid(verb: str):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"mount/cmd/{verb} <- {msg!r:.300}"
        assert isinstance(reply, M.Reply), f"{where}: {reply!r:.300}"
        if verb == "goto":
            try:
                check_position(*resolve_target(msg), geometry_of(MOUNT), MOUNT_SITE)
                should = None
            except Rejected as exc:
                should = str(exc)
            if should is not None:
                assert_rejected(reply, where, should)
                h._unchanged(before, 1, "a rejected goto")
                return
            assert reply.accepted and reply.cmd_id > 0, f"{where}: a goto within the limits refused: {reply}"
            mount_settle(h, reply.cmd_id)
            return
        assert reply.accepted, f"{where}: refused: {reply}"
        if verb == "heartbeat":
            assert reply.reason == "not tracking"
            assert h.observe() == before, f"{where}: a heartbeat changed the mount"
        elif verb == "stop":
            assert h.observe()[0] == before[0], f"{where}: a stop moved the dish"
        else:  # stow, home
            mount_settle(h, reply.cmd_id)
    return judge


@pytest.fixture(scope="module")
def mount(mount_stack):
    obs = mount_observe(mount_stack)
    verbs = {v: Handler(f"mount/cmd/{v}", KEYS.cmd("mount", v), mount_stack, mount_on_valid(v), obs,
                        service="mount") for v in ("goto", "stop", "stow", "home", "heartbeat")}
    verbs["*"] = Handler("mount/cmd/<unknown>", "", mount_stack, None, obs, refuse_all=True, service="mount")
    return verbs


coord = st.floats(-M.ANGLE, M.ANGLE) | st.floats(-85.0, 85.0) | st.sampled_from([-M.ANGLE, M.ANGLE, 0.0, 85.0, -85.0])


@st.composite
def goto_bodies(draw) -> list[dict]:
    """Gotos with a valid pair: inside the limits, at their edges, outside them, below the mask."""
    out = []
    for _ in range(draw(st.integers(1, 3))):
        body = {"commander": draw(st.text(max_size=10)), "track": draw(st.booleans())}
        if draw(st.booleans()):
            body.update(x_deg=draw(coord), y_deg=draw(coord))
        else:
            body.update(az_deg=draw(st.floats(-M.ANGLE, M.ANGLE)),
                        el_deg=draw(st.floats(-90.0, 90.0) | st.sampled_from([-90.0, 90.0, 10.0, 9.999, 80.0])))
        out.append(body)
    return out


@fuzz(27)
@given(batch=requests(M.MountGoto, variants=goto_bodies()))
def test_mount_goto(mount, batch):
    mount["goto"].run(batch)


@pytest.mark.parametrize("verb", ["stop", "stow", "home", "heartbeat"])
@fuzz(47)
@given(batch=requests(M.Command))
def test_mount_commands(mount, verb, batch):
    mount[verb].run(batch)


VERB = st.text(st.characters(codec="utf-8", exclude_characters="/"), min_size=0, max_size=24)


@st.composite
def unknown_verb(draw, service: str, known: tuple[str, ...]) -> tuple[str, list]:
    verb = draw(VERB.filter(lambda v: v not in known))
    cls = draw(st.sampled_from([M.Command, M.MountGoto, M.AgentStart, M.DwellRequest, None]))
    return f"{KEYS.prefix}/{service}/cmd/{verb}/by/{LOGIN}", draw(requests(cls, optional=True))


@fuzz(35)  # (31 gave 9,854 requests in one whole-suite run: the batches' sizes vary with the drawn types)
@given(case=unknown_verb("mount", ("goto", "stop", "stow", "home", "heartbeat")))
def test_mount_unknown_verbs(mount, case):
    key, batch = case
    dataclasses.replace(mount["*"], key=key).run(batch)


# =============================================================== the SDR

def sdr_on_valid(verb: str):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"sdr/cmd/{verb} <- {msg!r:.300}"
        if verb == "reset":
            assert isinstance(reply, M.Reply) and reply.accepted and reply.reason == "noise floor reset", where
            return
        assert isinstance(reply, M.SnrMeasurement), f"{where}: {reply!r:.300}"
        assert reply.label == msg.label and reply.n_samples == ReceiverConfig().samples_per_dwell, where
        assert reply.dwell_id == msg.dwell_id or msg.dwell_id == 0, where
        assert reply.t_end >= reply.t_start, where
    return judge


@pytest.fixture(scope="module")
def sdr(sdr_stack):
    return {v: Handler(f"sdr/cmd/{v}", KEYS.cmd("sdr", v), sdr_stack, sdr_on_valid(v), service="sdr")
            for v in ("dwell", "reset")} | {
        "*": Handler("sdr/cmd/<unknown>", "", sdr_stack, None, refuse_all=True, service="sdr")}


# A recording is written where the request says, on the SDR's host: here this process, as root may be.  The
# fuzzing runs with its working directory in a temporary one (a relative directory lands there), and a
# directory that would leave it (absolute, `~`, `..`) is moved under it before it is sent.

def inside(directory: str, root: Path) -> str:
    """`directory` kept under `root` (the working directory while fuzzing): absolute, `~` and `..` re-rooted
    (a `~user` of no user stays: it names no directory)."""
    rel = "/".join("_" if part == ".." else part for part in directory.split("/")).lstrip("/")
    if rel.startswith("~"):
        try:
            Path(rel.split("/")[0]).expanduser()
            rel = "_" + rel[1:]
        except RuntimeError:
            pass
    if rel == directory:
        return directory
    return str(root / rel) if rel else str(root)


def contained(batch: list, root: Path) -> list:
    """The batch with every sdr.record body's directory kept under `root` (the rest of each payload as drawn)."""
    out = []
    for p, why in batch:
        try:
            obj = msgpack.unpackb(p, raw=False, strict_map_key=False) if p is not None else None
        except Exception:  # not msgpack, or not decodable as text: no directory the SDR would use
            out.append((p, why))
            continue
        body = obj.get("body") if isinstance(obj, dict) else None
        if isinstance(body, dict) and isinstance(body.get("directory"), str):
            moved = inside(body["directory"], root)
            if moved != body["directory"]:
                p = pack({**obj, "body": {**body, "directory": moved}})
        out.append((p, why))
    return out


def files_under(root: Path) -> frozenset:
    return frozenset(str(q.relative_to(root)) for q in root.rglob("*"))


def sdr_record_on_valid(root: Path):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"sdr/cmd/record <- {msg!r:.300}"
        files = before[0]
        assert isinstance(reply, M.Reply), f"{where}: {reply!r:.300}"
        if not reply.accepted:  # nothing written, and for the reason the recorder's checks give
            assert_rejected(reply, where)
            assert h.observe() == before, f"{where}: a refused recording changed {root} or the recorder"
            try:
                recording_paths(msg.directory, msg.session_id)
            except RecordingError as exc:
                assert str(exc) in reply.reason, f"{where}: {reply.reason!r:.300}, expected {exc}"
            return
        assert SESSION_NAME.fullmatch(msg.session_id) and msg.directory, f"{where}: accepted: {reply!r:.300}"
        meta, data = Path(reply.data.meta), Path(reply.data.data)
        assert meta.parent == data.parent and meta.parent.is_relative_to(root), where
        assert str(meta.relative_to(root)) not in files and str(data.relative_to(root)) not in files, where
        if msg.check_only:
            assert h.observe() == before, f"{where}: a check opened something"
            return
        assert meta.is_file() and data.is_file() and json.loads(meta.read_text())["global"], where
        stop = answer(h.t, KEYS.cmd("sdr", "record_stop"), pack(env("command", {"commander": SRC})))
        assert isinstance(stop, M.Reply) and stop.accepted and f"IQ recording {msg.session_id} ended" in stop.reason
        assert h.observe()[1] is None, f"{where}: still recording after record_stop"
    return judge


def sdr_record_stop_on_valid(h: Handler, msg, reply, before) -> None:
    assert isinstance(reply, M.Reply) and reply.accepted and reply.reason == "no IQ recording running", reply


@pytest.fixture(scope="module")
def record_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fuzz-iq")
    (root / "a-file").write_text("not a directory")
    return root


@pytest.fixture(scope="module")
def recorder(sdr_stack, record_root):
    def observe():
        return files_under(record_root), state_of(sdr_stack.t, "sdr")["recording"]["current"]
    return {"record": Handler("sdr/cmd/record", KEYS.cmd("sdr", "record"), sdr_stack, sdr_record_on_valid(record_root),
                              observe, service="sdr"),
            "record_stop": Handler("sdr/cmd/record_stop", KEYS.cmd("sdr", "record_stop"), sdr_stack,
                                   sdr_record_stop_on_valid, observe, service="sdr")}


# Directories and session ids at the recorder's edges: none, here, deeper, a file, up and out, home, no one's
# home, a NUL, one component or the whole path over the system's limits; session ids mostly new and valid
# (the recorder looks at the directory only then), some that no file can be named.
RECORD_DIRS = st.sampled_from(["", ".", "iq", "iq/deeper/still", "a-file", "a-file/below", "../out", "/", "~",
                               "~nobody-here/iq", "iq/a\0b", "d" * 256, "/".join(["d" * 200] * 20 + ["d" * 75]),
                               "é" * 200]) | st.text(max_size=16)
SESSION_IDS = st.one_of(st.from_regex(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,11}", fullmatch=True),
                        st.from_regex(r"[a-z]{1,12}", fullmatch=True), st.just("x" * 128),
                        st.sampled_from([".hidden", "", "a/b", "..", "x" * 127 + "/"]) | st.text(max_size=12))


@fuzz(52)
@given(batch=requests(M.IqRecord, overrides={"directory": RECORD_DIRS, "session_id": SESSION_IDS}))
def test_sdr_record(recorder, record_root, batch):
    with contextlib.chdir(record_root):
        recorder["record"].run(contained(batch, record_root))


@fuzz(47)
@given(batch=requests(M.Command, optional=True))
def test_sdr_record_stop(recorder, batch):
    recorder["record_stop"].run(batch)


@fuzz(43)
@given(batch=requests(M.DwellRequest))
def test_sdr_dwell(sdr, batch):
    sdr["dwell"].run(batch)


@fuzz(47)
@given(batch=requests(M.Command, optional=True))
def test_sdr_reset(sdr, batch):
    sdr["reset"].run(batch)


@fuzz(37)
@given(case=unknown_verb("sdr", ("dwell", "reset", "record", "record_stop")))
def test_sdr_unknown_verbs(sdr, case):
    key, batch = case
    dataclasses.replace(sdr["*"], key=key).run(batch)


# =============================================================== the ephemeris

T_BASE = load_scenario(ROOT / "scenarios" / "paper-m33.toml").t_start
TLE = {"kind": "tle", "name": "GEO 119.5E",
       "line1": "1 28786U 06020A   25245.50000000  .00000000  00000-0  00000-0 0  9992",
       "line2": "2 28786   0.0000   0.0000 0000000   0.0000 281.3907  1.00273791    14"}
SKY = [{"kind": "catalog", "name": "M33"}, {"kind": "radec", "ra_deg": 202.784534, "dec_deg": 30.509155}, TLE]
WALK = {"kind": "random_walk", "x0_deg": 10.0, "y0_deg": 20.0, "sigma_v_deg_s": 0.01, "tau_s": 600.0,
        "max_speed_deg_s": 0.05, "seed": 1, "t0": T_BASE, "duration_s": 120.0}
# Each kind's numbers and their ranges (shared/physics/targets.py).
TARGET_NUMBERS = {
    "fixed": {"az_deg": (-360, 360), "el_deg": (-90, 90), "x_deg": (-90, 90), "y_deg": (-90, 90)},
    "radec": {"ra_deg": (0, 360), "dec_deg": (-90, 90)},
    "random_walk": {"x0_deg": (-89, 89), "y0_deg": (-89, 89), "sigma_v_deg_s": (0, 10), "tau_s": (1e-3, 1e9),
                    "max_speed_deg_s": (0, 10), "duration_s": (1, 30 * 86400), "bound_deg": (1, 89),
                    "seed": (0, 2 ** 32 - 1), "t0": (None, None)},
}
# A random walk is integrated on a 1 s grid when its spec is first seen (~1 ms a minute of it, and
# ~60 ms for the hour past its end): the valid ones drawn here are at most WALK_MAX_S long, and the
# longest one allowed is test_a_month_long_random_walk_is_answered_in_good_time's.
WALK_MAX_S = 600.0


def bad_numbers(lo, hi) -> list:
    out = [math.nan, math.inf, -math.inf, "1", True, None, [1.0], {"a": 1}]
    out += [] if lo is None else [math.nextafter(float(lo), -math.inf), lo - 1e6]
    out += [] if hi is None else [math.nextafter(float(hi), math.inf), hi + 1e6]
    return out


@st.composite
def fixed_target(draw) -> dict:
    if draw(st.booleans()):
        t = {"kind": "fixed", "az_deg": draw(st.floats(-360, 360)), "el_deg": draw(st.floats(-90, 90))}
    else:
        t = {"kind": "fixed", "x_deg": draw(st.floats(-90, 90)), "y_deg": draw(st.floats(-90, 90))}
    if draw(st.booleans()):
        t["name"] = draw(st.text(max_size=20) | st.just("n" * 8000))
    return t


@st.composite
def target_variant(draw, walks: bool = True) -> tuple[dict, str]:
    """A target spec and how costly it is: fixed ones freely; the sky kinds only with a bad value
    (a new valid sky spec costs ~0.6 s of astropy); random walks at most WALK_MAX_S long."""
    n = draw(st.integers(0, 23))  # (hypothesis favours the ends of a range: the rare kinds sit in the middle)
    kind = ("walk" if walks else "fixed") if n == 12 else "sky" if n in (9, 10, 11) else "junk" if n == 13 else "fixed"
    if kind == "fixed":
        t = draw(fixed_target())
        change = draw(st.integers(0, 3))
        if change == 1:  # a number out of range or of the wrong type
            key = draw(st.sampled_from([k for k in t if k.endswith("_deg")]))
            t[key] = draw(st.sampled_from(bad_numbers(*TARGET_NUMBERS["fixed"][key])))
        elif change == 2:  # an unknown key, a missing one, another kind's key
            t[draw(st.sampled_from(["speed", "ra_deg", "line1", "x0_deg", ""]))] = 1.0
        elif change == 3:
            t.pop(draw(st.sampled_from(sorted(k for k in t if k != "kind"))), None)
        return t, "fixed"
    if kind == "sky":
        t = dict(draw(st.sampled_from(SKY)))
        change = draw(st.integers(0, 3))
        if change == 1 and t["kind"] == "radec":
            key = draw(st.sampled_from(["ra_deg", "dec_deg"]))
            t[key] = draw(st.sampled_from(bad_numbers(*TARGET_NUMBERS["radec"][key])))
        elif change == 1 and t["kind"] == "catalog":
            t["name"] = draw(st.text(max_size=12).filter(lambda n: n.replace(" ", "").lower() not in ("m33", "m31"))
                             | st.just("q" * 8000) | st.just("\x01" * 8000))
        elif change == 1:
            t[draw(st.sampled_from(["line1", "line2"]))] = draw(st.text(max_size=80) | st.sampled_from([5, None, []]))
        elif change == 2:
            t["bogus"] = draw(JUNK)
        elif change == 3:
            t["kind"] = draw(st.text(max_size=10) | st.sampled_from([None, 5, "Catalog", "fixed "]))
        # Still a sky kind: its times stay in the window cached at the start (a junk TLE builds its
        # grid before it parses its lines: ~0.6 s a new window; huge spans are
        # test_a_sky_query_over_a_huge_time_span_is_refused's).
        return t, "sky" if t["kind"] in ("catalog", "radec", "tle") else "fixed"
    if kind == "walk":
        t = dict(WALK)
        key = draw(st.sampled_from(sorted(TARGET_NUMBERS["random_walk"])))
        lo, hi = TARGET_NUMBERS["random_walk"][key]
        if key == "duration_s":
            hi = WALK_MAX_S
        good = st.floats(lo, hi) | st.sampled_from([lo, hi]) if lo is not None else st.floats(T_BASE - 1e6, T_BASE + 1e6)
        t[key] = draw(good | st.sampled_from(bad_numbers(lo, TARGET_NUMBERS["random_walk"][key][1])))
        if key in ("seed", "t0", "duration_s") and isinstance(t[key], float) and math.isfinite(t[key]):
            t[key] = float(round(t[key]) if key == "seed" else t[key])
        if key == "duration_s" and isinstance(t[key], float) and WALK_MAX_S < t[key] <= 30 * 86400:
            t[key] = WALK_MAX_S
        return t, "walk"
    return draw(st.dictionaries(st.text(max_size=8), JUNK, max_size=4)), "fixed"


def config_fields(cls) -> list[Field]:
    return [dataclasses.replace(f, optional=False, required=False) for f in fields_of(cls)
            if not dataclasses.is_dataclass(f.tp)]


@st.composite
def config_table(draw, cls, base: dict | None = None) -> dict:
    """A config table ([site], [mount], ...) with one key drawn valid, at an edge or bad."""
    table = dict(base or {})
    fs = config_fields(cls)
    if not fs:
        return table
    f = draw(st.sampled_from(fs))
    pick = draw(st.integers(0, 3))
    if pick == 0:
        table[f.name] = draw(valid_value(f))
    elif pick == 1:
        table[f.name] = draw(st.sampled_from(invalid_values(f) or [None]))
    elif pick == 2:
        table[draw(st.text(max_size=8).filter(lambda k: k not in {x.name for x in fs}))] = draw(JUNK)
    else:
        table.pop(f.name, None)
    return table


@st.composite
def site_table(draw):
    return draw(st.none() | config_table(SiteConfig, {"name": SITE}))


@st.composite
def position_queries(draw) -> list[dict]:
    out = []
    for _ in range(draw(st.integers(2, 5))):
        target, cost = draw(target_variant())
        if cost == "sky":
            times = draw(st.lists(st.floats(T_BASE, T_BASE + 5 * 3600), min_size=1, max_size=8))
            site = None
        elif cost == "walk":
            t0 = target.get("t0") if isinstance(target.get("t0"), float) else T_BASE
            times = draw(st.lists(st.floats(t0 - 100, t0 + WALK_MAX_S + 4000) if math.isfinite(t0) else st.just(0.0),
                                  min_size=1, max_size=8))
            site = None
        else:
            times = draw(st.lists(st.floats(allow_nan=False, allow_infinity=False) | st.integers(-2 ** 53, 2 ** 53),
                                  min_size=1, max_size=8))
            site = draw(site_table())
        out.append({"target": target, "times": times, **({"site": site} if site is not None else {})})
    return out


LOCAL_EPHEMERIS = Ephemeris(SiteConfig(name=SITE))


def ephemeris_on_valid(h: Handler, q: M.PositionQuery, reply, before) -> None:
    where = f"ephemeris <- {q!r:.300}"
    sky = q.target.get("kind") in ("catalog", "radec", "tle")
    try:
        want = None if sky else LOCAL_EPHEMERIS.position(q)
    except ValueError as exc:  # TargetSpecError, ConfigError, a malformed TLE: all refused
        assert_rejected(reply, where, str(exc))
        return
    if isinstance(reply, M.Reply):  # a sky target whose lines or name do not load
        assert sky, f"{where}: refused: {reply}"
        assert_rejected(reply, where)
        return
    assert isinstance(reply, M.Position), f"{where}: {reply!r:.300}"
    assert len(reply.az_deg) == len(reply.el_deg) == len(reply.above_limit) == len(q.times), where
    if want is not None:
        assert reply == want, f"{where}: {reply!r:.300} != {want!r:.300}"


@pytest.fixture(scope="module")
def ephemeris(eph_stack):
    # Each sky target's grid once, over every time the fuzzing asks (~0.6 s each, then cached).
    for target in SKY:
        body = {"target": target, "times": [T_BASE - 10.0, T_BASE + 5 * 3600 + 10.0]}
        assert isinstance(answer(eph_stack.t, KEYS.query("ephemeris", "position"),
                                 pack(env("ephemeris.position_query", body))), M.Position)
    return Handler("ephemeris/query/position", KEYS.query("ephemeris", "position"), eph_stack, ephemeris_on_valid,
                   service="ephemeris")


@fuzz(47)
@given(batch=requests(M.PositionQuery, overrides={"target": st.just(FIXED_TARGET), "site": st.none()},
                      variants=position_queries()))
def test_ephemeris_position(ephemeris, batch):
    ephemeris.run(batch)


# =============================================================== the sim

SCENARIOS = {name: load_scenario(ROOT / "scenarios" / f"{name}.toml").to_dict() for name in ("paper-m33",)}
BASE_SCENARIO = SCENARIOS["paper-m33"]
FIXED_SCENARIO = {**BASE_SCENARIO, "target": dict(FIXED_TARGET)}
WALK_SCENARIO = {**BASE_SCENARIO, "target": dict(WALK), "agent": {**BASE_SCENARIO["agent"], "knowledge": "start"}}
TEMPLATES = [FIXED_SCENARIO, FIXED_SCENARIO, FIXED_SCENARIO, BASE_SCENARIO, {**BASE_SCENARIO, "target": TLE}]
SECTIONS = {"scenario": ScenarioMeta, "site": SiteConfig, "mount": MountConfig, "receiver": ReceiverConfig,
            "sim": SimConfig, "agent": AgentConfig}
DATES = ["2025-08-21T20:00:00+07:00", "2025-08-21T20:00:00", "2025-08-21", "garbage", "", 5, None, [],
         "0001-01-01T00:00:00+00:00", "9999-12-31T23:59:59+00:00", "0001-01-01T00:00:00+14:00",
         "2025-08-21T19:59:59+07:00", "2025-09-20T20:00:00+07:00", "2025-08-21T20:00:00.000001+07:00"]


@st.composite
def scenario_variant(draw) -> dict:
    """A whole scenario (Scenario.to_dict()) with one thing changed: a config value valid, at an
    edge or bad, a section or key unknown or missing, the dates, the target."""
    # A random walk is integrated when its scenario loads (~40 ms a time, 4 times a case): rarely.
    template = WALK_SCENARIO if rarely(draw, 150) else draw(st.sampled_from(TEMPLATES))
    sc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in template.items()}
    what = draw(st.sampled_from(["section", "section", "section", "dates", "target", "unknown", "drop", "junk"]))
    if what == "section":
        name = draw(st.sampled_from(sorted(SECTIONS)))
        sc[name] = draw(config_table(SECTIONS[name], sc.get(name)))
        if name == "receiver" and isinstance(sc[name].get("samples_per_dwell"), int) and sc[name]["samples_per_dwell"] > 4096:
            sc[name]["samples_per_dwell"] = 4096  # loads of 2**20-sample receivers make every later dwell slow
    elif what == "dates":
        sc["scenario"] = {**sc["scenario"], draw(st.sampled_from(["start", "end"])): draw(st.sampled_from(DATES))}
    elif what == "target":
        sc["target"] = draw(target_variant(walks=False))[0]
    elif what == "unknown":
        sc[draw(st.text(max_size=10).filter(lambda k: k not in sc))] = draw(JUNK)
    elif what == "drop":
        sc.pop(draw(st.sampled_from(sorted(sc))))
    else:
        sc[draw(st.sampled_from(sorted(sc)))] = draw(JUNK)
    return sc


@st.composite
def sim_loads(draw) -> list[dict]:
    return [{"scenario": draw(scenario_variant()), "seed": draw(st.integers(0, 2 ** 32 - 1))}
            for _ in range(draw(st.integers(1, 2)))]


def load_oracle(scenario: dict, seed: int | None):
    """What loading a scenario gives: the Scenario, or the exception refusing it."""
    try:
        return from_dict(scenario).with_seed(seed)
    except Exception as exc:  # ConfigError, the ValueErrors it lets through, and bugs
        return exc


def sim_on_valid(verb: str):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"sim {verb} <- {msg!r:.300}"
        if verb == "load":
            want = load_oracle(msg.scenario, msg.seed)
            if isinstance(want, Exception):
                assert_rejected(reply, where, str(want))
                return
            assert isinstance(reply, M.Reply) and reply.accepted, f"{where}: {reply!r:.300}"
            assert reply.data.t == want.t_start, where
            # back to the stack's own scenario, so the other handlers' checks stand
            again = answer(h.t, h.key, pack(env("sim.load", {"scenario": FIXED_SCENARIO, "seed": 1})))
            assert isinstance(again, M.Reply) and again.accepted, again
        elif verb == "truth":
            from shared.fields import QUERY_WINDOW_S

            if abs(msg.t - state_of(h.t, "sim")["t"]) > QUERY_WINDOW_S:  # years from the sim's clock
                assert_rejected(reply, where, "years from the sim's clock")
                return
            assert isinstance(reply, M.Truth) and reply.t == msg.t, f"{where}: {reply!r:.300}"
            assert 0.0 <= reply.gain <= 1.0 and reply.error_deg >= 0.0, where
        elif verb == "hw/mount/goto":
            assert isinstance(reply, M.HwPose), f"{where}: {reply!r:.300}"
            assert state_of(h.t, "sim")["moves"] == before + 1, where
        elif verb == "hw/mount/stop":
            assert isinstance(reply, M.HwEmpty), f"{where}: {reply!r:.300}"
        elif verb == "hw/mount/read":
            assert isinstance(reply, M.HwPose) and not reply.moving, f"{where}: {reply!r:.300}"
        elif verb == "hw/mount/home":
            # The zenith calibration ends at the axes' zero, to a micro-step (sim_svc/homing.py).
            assert isinstance(reply, M.HwPose) and not reply.moving, f"{where}: {reply!r:.300}"
            assert max(abs(a) for a in state_of(h.t, "sim")["true_axes_deg"]) <= 0.0005 + 1e-12, where
        elif verb == "hw/sdr/iq":
            assert isinstance(reply, M.HwIq), f"{where}: {reply!r:.300}"
            assert len(reply.iq) == 8 * ReceiverConfig().samples_per_dwell, where
    return judge


@pytest.fixture(scope="module")
def sim(sim_stack):
    moves = lambda: state_of(sim_stack.t, "sim")["moves"]  # noqa: E731
    keys = {"load": KEYS.cmd("sim", "load"), "truth": KEYS.query("sim", "truth"),
            "hw/mount/goto": KEYS.hw("mount", "goto"), "hw/mount/stop": KEYS.hw("mount", "stop"),
            "hw/mount/read": KEYS.hw("mount", "read"), "hw/mount/home": KEYS.hw("mount", "home"),
            "hw/sdr/iq": KEYS.hw("sdr", "iq")}
    labels = {"load": "sim/cmd/load", "truth": "sim/query/truth"}
    return {v: Handler(labels.get(v, f"sim/{v}"), k, sim_stack, sim_on_valid(v),
                       moves if v == "hw/mount/goto" else (lambda: None), service="sim") for v, k in keys.items()}


@fuzz(49)
@given(batch=requests(M.SimLoad, overrides={"scenario": st.just({})}, variants=sim_loads()))
def test_sim_load(sim, batch):
    sim["load"].run(batch)


@fuzz(66)
@given(batch=requests(M.TruthQuery))
def test_sim_truth(sim, batch):
    sim["truth"].run(batch)


@fuzz(34)
@given(batch=requests(M.HwGoto))
def test_sim_hw_goto(sim, batch):
    sim["hw/mount/goto"].run(batch)


@fuzz(60)
@given(batch=requests(M.HwIqRequest))
def test_sim_hw_iq(sim, batch):
    sim["hw/sdr/iq"].run(batch)


@pytest.mark.parametrize("verb", ["hw/mount/stop", "hw/mount/read", "hw/mount/home"])
@fuzz(50)  # the smallest batches (no payload to vary): 37 gave 9,575 to 13,300 cases from run to run
@given(batch=requests(None, optional=True))
def test_sim_hw_no_payload(sim, verb, batch):
    sim[verb].run(batch)


def test_unknown_sim_commands_get_no_answer_and_change_nothing(sim_stack):
    # The sim's queryables are declared on their exact keys (docs/PROTOCOL.md section 3).
    before = state_of(sim_stack.t, "sim")
    for verb in ("warp", "loadx", "Load"):
        assert list(sim_stack.t.get(KEYS.cmd("sim", verb), pack(env("command", {"commander": "x"})), 0.2)) == []
    assert state_of(sim_stack.t, "sim") == before


# =============================================================== the agent

# What must not load: a path that is there (the shipped models), a registry name that exists.
REAL_MODELS = {"rl", "rl-paper"}


@st.composite
def agent_starts(draw) -> list[dict]:
    """Starts that must all be refused (a valid one would start a session): a bad scenario, a
    policy that does not exist, a learned policy whose model does not load."""
    out = []
    for _ in range(draw(st.integers(1, 2))):
        body = {"scenario": draw(scenario_variant()), "policy": draw(st.sampled_from(NAMES) | st.text(max_size=12)),
                "seed": draw(st.none() | st.integers(0, 2 ** 32 - 1))}
        for name, s in (("record_path", st.text(max_size=20)), ("session_id", st.text(max_size=20)),
                        ("preempt", st.booleans())):
            if draw(st.booleans()) and name in {f.name for f in FIELDS[M.AgentStart]}:
                body[name] = draw(s)
        body["model"] = draw(st.sampled_from(["", "registry:nope", "registry:", "/nonexistent/policy.pt", "models",
                                              "registry:" + "r" * 64]) | st.text(max_size=20))
        out.append(refusable(body))
    return out


def refusable(body: dict) -> dict:
    """The same start, changed where it would be accepted so that it is not."""
    if isinstance(load_oracle(body["scenario"], body.get("seed")), Exception) or body["policy"] not in NAMES:
        return body
    if body["policy"] in CLASSICAL:
        return {**body, "policy": body["policy"] + "-nope"}
    model = body.get("model", "")
    if model.startswith("registry:"):
        return {**body, "model": "registry:nope"} if model[len("registry:"):] in REAL_MODELS else body
    try:
        there = not model or Path(model).exists()
    except (ValueError, OSError):  # a NUL in the path, a component over 255 bytes: no model there
        return body
    return {**body, "model": "registry:nope"} if there else body


def agent_on_valid(verb: str):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"agent/cmd/{verb} <- {msg!r:.300}"
        if verb == "start":
            assert_rejected(reply, where)
            st_ = state_of(h.t, "agent")
            assert st_["phase"] == "IDLE" and st_["session_id"] == "", f"{where}: a session started: {st_}"
        elif verb == "stop":
            assert isinstance(reply, M.Reply) and reply.accepted and reply.reason == "no session running", where
        else:
            assert_rejected(reply, where, "no session running")
    return judge


@pytest.fixture(scope="module")
def agent(agent_stack):
    def observe():
        st_ = state_of(agent_stack.t, "agent")
        return st_["phase"], st_["session_id"]
    h = {v: Handler(f"agent/cmd/{v}", KEYS.cmd("agent", v), agent_stack, agent_on_valid(v), observe, service="agent")
         for v in ("start", "stop", "model")}
    h["*"] = Handler("agent/cmd/<unknown>", "", agent_stack, None, observe, refuse_all=True, service="agent")
    return h


@fuzz(31)
@given(batch=requests(M.AgentStart, overrides={"scenario": st.just({}), "model": st.just("")},
                      variants=agent_starts()))
def test_agent_start(agent, batch):
    agent["start"].run(batch)


@fuzz(47)
@given(batch=requests(M.Command, optional=True))
def test_agent_stop(agent, batch):
    agent["stop"].run(batch)


@fuzz(67)
@given(batch=requests(M.AgentModel))
def test_agent_model(agent, batch):
    agent["model"].run(batch)


@fuzz(39)
@given(case=unknown_verb("agent", ("start", "stop", "model")))
def test_agent_unknown_verbs(agent, case):
    key, batch = case
    dataclasses.replace(agent["*"], key=key).run(batch)


# =============================================================== the trainer

REGISTRY = ModelRegistry()


def trainer_on_valid(verb: str):
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"trainer/query/{verb} <- {msg!r:.300}"
        if verb == "models":
            assert isinstance(reply, M.ModelList), f"{where}: {reply!r:.300}"
            assert [m["name"] for m in reply.models] == REGISTRY.names(), where
        elif msg.name in REGISTRY.names():
            assert isinstance(reply, M.ModelBlob) and reply.weights == REGISTRY.weights(msg.name), where
        else:
            assert_rejected(reply, where, "unknown model")
    return judge


@pytest.fixture(scope="module")
def trainer(agent_stack):
    return {v: Handler(f"trainer/query/{v}", KEYS.query("trainer", v), agent_stack, trainer_on_valid(v),
                       service="trainer") for v in ("models", "model")}


@fuzz(40)
@given(batch=requests(None, optional=True))
def test_trainer_models(trainer, batch):
    trainer["models"].run(batch)


@fuzz(67)
@given(batch=requests(M.ModelQuery, overrides={"name": st.text(max_size=70) | st.sampled_from(["rl", "rl-paper",
                                                                                             "../rl", "rl/", ""])}))
def test_trainer_model(trainer, batch):
    trainer["model"].run(batch)


# =============================================================== the job board and a worker

def board_on_valid(verb: str):
    """No worker is connected to the fuzzed board: nothing it is asked can start, end or change a job."""
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"trainer/{verb} <- {msg!r:.300}"
        if verb == "jobs":
            assert isinstance(reply, M.JobList) and reply.jobs == [], f"{where}: {reply!r:.300}"
        elif verb == "submit":
            assert_rejected(reply, where, "worker")
        else:
            assert_rejected(reply, where, "unknown job")
        assert state_of(h.t, "trainer")["jobs"] == {}, where
    return judge


BOARD_KEYS = {"submit": KEYS.cmd("trainer", "submit"), "cancel": KEYS.cmd("trainer", "cancel"),
              "checkpoint": KEYS.cmd("trainer", "checkpoint"), "job_end": KEYS.cmd("trainer", "job_end"),
              "jobs": KEYS.query("trainer", "jobs")}


@pytest.fixture(scope="module")
def board(agent_stack):
    return {v: Handler(subject_for(key).key, key, agent_stack, board_on_valid(v), service="trainer")
            for v, key in BOARD_KEYS.items()}


@fuzz(40)
@given(batch=requests(M.TrainJob))
def test_trainer_submit(board, batch):
    board["submit"].run(batch)


@fuzz(67)
@given(batch=requests(M.JobRef))
def test_trainer_cancel(board, batch):
    board["cancel"].run(batch)


@fuzz(42)
@given(batch=requests(M.JobCheckpoint))
def test_trainer_checkpoint(board, batch):
    board["checkpoint"].run(batch)


@fuzz(36)
@given(batch=requests(M.JobEnd))
def test_trainer_job_end(board, batch):
    board["job_end"].run(batch)


@fuzz(38)
@given(batch=requests(None, optional=True))
def test_trainer_jobs(board, batch):
    board["jobs"].run(batch)


WORKER_INSTANCE = "fuzzed"


@pytest.fixture(scope="module")
def worker_stack(tmp_path_factory):
    from trainer_svc.worker.__main__ import SERVICE as WORKER

    m = MemoryStack()
    m.running["worker"] = WORKER.start(["--site", SITE, "--instance", WORKER_INSTANCE, "--runs",
                                        str(tmp_path_factory.mktemp("fuzz-runs"))], m.hub.transport())
    yield Stack("worker", m)
    m.close()


def worker_on_valid(verb: str):
    """Only the job board hands out work (the fuzzer is not it), and the worker runs nothing."""
    def judge(h: Handler, msg, reply, before) -> None:
        where = f"worker/{verb} <- {msg!r:.300}"
        if verb == "state":
            assert isinstance(reply, M.WorkerState) and reply.worker == WORKER_INSTANCE and not reply.busy, where
        else:
            assert_rejected(reply, where, "jobs come from the trainer's job board" if verb == "run" else
                            "is not running here")
        assert not answer(h.t, KEYS.at("worker", WORKER_INSTANCE, "state"), None).busy, where
    return judge


@pytest.fixture(scope="module")
def worker(worker_stack):
    return {v: Handler(f"worker/at/<instance>/{v}", KEYS.at("worker", WORKER_INSTANCE, v), worker_stack,
                       worker_on_valid(v), service="worker") for v in ("run", "cancel", "state")}


@fuzz(40)
@given(batch=requests(M.WorkerRun))
def test_worker_run(worker, batch):
    worker["run"].run(batch)


@fuzz(67)
@given(batch=requests(M.JobRef))
def test_worker_cancel(worker, batch):
    worker["cancel"].run(batch)


@fuzz(48)
@given(batch=requests(None, optional=True))
def test_worker_state(worker, batch):
    worker["state"].run(batch)


# =============================================================== every service's state

def state_on_valid(h: Handler, msg, reply, before) -> None:
    assert isinstance(reply, M.ServiceState) and reply.service == h.service, f"{h.key}: {reply!r:.300}"


# The stack each fuzzed service runs in (the study server and the viewer are not fuzzed: their only request is
# their state).
STACK_OF = {"mount": "mount_stack", "sim": "sim_stack", "sdr": "sdr_stack", "ephemeris": "eph_stack",
            "agent": "agent_stack", "trainer": "agent_stack", "worker": "worker_stack"}


@pytest.mark.parametrize("service", sorted(STACK_OF))
@fuzz(7)
@given(batch=requests(None, optional=True))
def test_state_queryables(request, service, batch):
    stack = request.getfixturevalue(STACK_OF[service])
    # One handler (ServiceRuntime._serve_state) that every service serves: counted once, and per service.
    Handler("<service>/state", KEYS.state(service), stack, state_on_valid, service=service).run(batch)
    CASES[f"{service}/state"] += len(batch)


# =============================================================== the schema on its own

@fuzz(14)
@given(cls=st.sampled_from(ALL_TYPES), data=st.data())
def test_decode_refuses_with_schema_errors_only(cls, data):
    """Any payload decodes to a message that encodes back to itself, or raises SchemaError: never
    another exception, whatever the bytes."""
    batch = data.draw(requests(cls, huge_every=8))
    CASES["shared.protocol.schema.decode"] += len(batch)
    for p, why in batch:
        if p is None:
            continue
        try:
            env_, msg = decode(p)
        except SchemaError as exc:
            assert str(exc) and len(str(exc)) < 2000, str(exc)[:300]
            assert why is None or why in str(exc), (why, str(exc)[:300])
            continue
        assert why is None, f"{why}: accepted {msg!r:.300}"
        again = decode(schema.encode(msg, src=env_.src, seq=env_.seq, t=env_.t))[1]
        assert type(again) is type(msg) and pack(again.to_body()) == pack(msg.to_body())


def fuzzed_keys() -> list[tuple[str, str]]:
    """(service, concrete key) of every request of shared/protocol/subjects.py that a fuzzed service serves."""
    out = []
    for s in SUBJECTS:
        if s.is_request:
            for service in (STACK_OF if s.service == "<service>" else (s.service,)):
                if service in STACK_OF:
                    key = f"{KEYS.prefix}/" + s.key.replace("<service>", service).replace("<instance>", WORKER_INSTANCE)
                    out.append((service, f"{key}/by/{LOGIN}" if s.kind == "cmd" else key))
    return out


def test_a_payload_over_the_size_limit_is_refused_by_every_handler(request, mount_stack):
    payload = pack(env("sim.hw_iq", {"t_start": 0.0, "t_end": 1.0, "sample_rate_hz": 1e6, "carrier_bin": 1,
                                     "iq": b"\0" * schema.MAX_PAYLOAD_BYTES}))
    keys = fuzzed_keys()
    assert {subject_for(k) for _, k in keys} == {s for s in SUBJECTS if s.is_request}, "a request no stack serves"
    moves = state_of(mount_stack.t, "sim")["moves"]
    for service, key in keys:
        stack = request.getfixturevalue(STACK_OF[service])
        # Refused before it is unpacked: more than the subject's largest valid payload.
        assert_rejected(answer(stack.t, key, payload), key, f"takes at most {subject_for(key).max_bytes} bytes")
    assert state_of(mount_stack.t, "sim")["moves"] == moves


def test_a_megabyte_commander_is_refused_and_never_reaches_the_state(mount_stack):
    t = mount_stack.t
    before = mount_observe(mount_stack)()
    for verb, body in (("goto", {"commander": HUGE_STR, "x_deg": 5.0, "y_deg": 10.0}),
                       ("stop", {"commander": HUGE_STR}), ("heartbeat", {"commander": "x", "reason": HUGE_STR})):
        reply = answer(t, KEYS.cmd("mount", verb), pack(env("mount.goto" if verb == "goto" else "command", body)))
        # Refused on its size before it is unpacked (a command is a few KiB), in a reason of one line.
        assert_rejected(reply, verb, f"takes at most {subject_for(KEYS.cmd('mount', verb)).max_bytes} bytes")
        assert len(reply.reason) < 200
    big_src = pack(env("command", {"commander": "x"}, src=HUGE_STR))
    assert_rejected(answer(t, KEYS.cmd("mount", "stop"), big_src), "stop", "takes at most")
    # Under the size limit, the field's own: a src of 1000 characters where 128 is the limit.
    long_src = pack(env("command", {"commander": "x"}, src="s" * 1000))
    assert_rejected(answer(t, KEYS.cmd("mount", "stop"), long_src), "stop", "field 'src' is 1000 characters long")
    assert mount_observe(mount_stack)() == before


# =============================================================== bugs the fuzzing found
# Each on its exact payload.  They were pinned as xfail(strict=True) while the fix was outside this
# test's files; the fixes have since landed in the working tree (shared/scenario.py, shared/physics/targets.py,
# agent_svc/service.py), so these are regression tests now.

def test_a_too_long_model_path_is_refused(agent_stack):
    """Was: agent_svc/service.py:99 caught only ValueError and BusError around policy_for(); a model
    path with a component over 255 bytes made Path.is_dir() in agent_svc/policies/rl.py:45
    (policy_file) raise OSError(ENAMETOOLONG): 'internal error: OSError: [Errno 36] File name too long'."""
    body = {"scenario": FIXED_SCENARIO, "policy": "rl", "model": "/tmp/" + "m" * 300}
    reply = answer(agent_stack.t, KEYS.cmd("agent", "start"), pack(env("agent.start", body)))
    assert_rejected(reply, "agent/cmd/start")


@pytest.mark.parametrize("verb", ["agent/cmd/start", "sim/cmd/load"])
def test_a_scenario_whose_target_is_not_a_map_is_refused(agent_stack, sim_stack, verb):
    """Was: shared/scenario.py:120 `dict(raw.get("target") or {})` raised TypeError for a target that is
    true but not a map (true, 5, [1]), which agent_svc/service.py:99 and sim_svc/service.py:57 did not
    catch: 'internal error: TypeError: 'bool' object is not iterable'."""
    scenario = {**FIXED_SCENARIO, "target": True}
    if verb == "agent/cmd/start":
        reply = answer(agent_stack.t, KEYS.cmd("agent", "start"),
                       pack(env("agent.start", {"scenario": scenario, "policy": "fit"})))
    else:
        reply = answer(sim_stack.t, KEYS.cmd("sim", "load"), pack(env("sim.load", {"scenario": scenario, "seed": 1})))
    assert_rejected(reply, verb)


@pytest.mark.process
def test_a_month_long_random_walk_is_answered_in_good_time():
    """Was: make_track integrated a random walk of up to 30 days (duration_s <= 2592000,
    shared/physics/targets.py:123) on a 1 s grid in a Python loop (shared/physics/targets.py:136): ~26 s of the
    ephemeris worker, answering nothing else meanwhile, for one query, and again for each new seed
    (agent.start and sim.load built the same walk twice each: from_dict, then with_seed)."""
    # The exact query, to an ephemeris service in a child process that gives up after `wait` s and
    # exits, so that a regression cannot leave a worker busy for the rest of the suite.
    import subprocess
    import sys
    import textwrap
    wait = 2.0
    body = {"target": {**WALK, "duration_s": 30 * 86400.0}, "times": [T_BASE]}
    code = textwrap.dedent(f"""
        import logging, os, sys
        sys.path[:0] = ["tests", "."]
        logging.disable(logging.CRITICAL)
        import msgpack
        from conftest import SITE, MemoryStack
        from shared.protocol.keys import Keys
        m = MemoryStack()
        m.service("ephemeris")
        payload = msgpack.packb({env("ephemeris.position_query", body)!r})
        print(len(list(m.transport().get(Keys(SITE).query("ephemeris", "position"), payload, {wait}))), flush=True)
        os._exit(0)
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["1"], f"no answer within {wait} s to a 30-day random walk"


@pytest.mark.parametrize("via", ["ephemeris/query/position", "sim/query/truth"])
def test_a_sky_query_over_a_huge_time_span_is_refused(eph_stack, sim_stack, via):
    """Was: TargetTrack._ensure_grid (shared/physics/targets.py:93-94) extended a sky target's 30 s grid from its
    old start to every time asked: an ephemeris query with times [0.0, 1.5e11] for a TLE (found by the
    fuzzing, before the TLE's lines are even parsed) asked numpy for 38 GiB, [T, T + 1e15] for M33 for
    2.4e14 floats, both 'internal error: MemoryError'; times a year apart took the worker 63 s and
    0.7 GB (a month: 5 s).  The same through sim/query/truth (sim_svc/world.py:182) for a sky scenario."""
    if via == "ephemeris/query/position":
        body = {"target": {"kind": "catalog", "name": "M33"}, "times": [T_BASE, T_BASE + 1e15]}
        reply = _answer_within(eph_stack, KEYS.query("ephemeris", "position"), body, "ephemeris.position_query", 10.0)
    else:
        load = answer(sim_stack.t, KEYS.cmd("sim", "load"), pack(env("sim.load", {"scenario": BASE_SCENARIO,
                                                                                  "seed": 1})))
        assert isinstance(load, M.Reply) and load.accepted, load
        try:  # the truth now (the target's grid is built around it), then far away
            assert isinstance(answer(sim_stack.t, KEYS.query("sim", "truth"), pack(env("sim.truth_query", {"t": T_BASE}))),
                              M.Truth)
            reply = _answer_within(sim_stack, KEYS.query("sim", "truth"), {"t": T_BASE + 1e15}, "sim.truth_query",
                                   10.0)
        finally:
            back = answer(sim_stack.t, KEYS.cmd("sim", "load"), pack(env("sim.load", {"scenario": FIXED_SCENARIO,
                                                                                      "seed": 1})))
            assert isinstance(back, M.Reply) and back.accepted, back
    assert not isinstance(reply, M.Reply) or not reply.reason.startswith("internal error"), reply.reason


@pytest.mark.parametrize("directory, check_only", [("d" * 256, True), ("é" * 200, False), ("~nobody-here/iq", False),
                                                    ("iq/a\0b", True), ("iq/a\0b", False)])
def test_a_recording_directory_the_system_cannot_name_is_refused(recorder, record_root, directory, check_only):
    """Was: recording_paths() (sdr_svc/recording.py:52-57) let Path.exists() raise OSError(ENAMETOOLONG) for a
    directory with a component over 255 bytes, and Path.expanduser() RuntimeError for `~user` of no user on the
    host: 'internal error: OSError: [Errno 36] File name too long', 'internal error: RuntimeError: Could not
    determine home directory.'.  A directory with a NUL passed the check (`check_only` accepted: Path.exists()
    says False for it) and the start then failed in mkdir with 'embedded null byte'."""
    before = recorder["record"].observe()
    with contextlib.chdir(record_root):
        reply = answer(recorder["record"].t, KEYS.cmd("sdr", "record"),
                       pack(env("sdr.record", {"directory": directory, "session_id": "s1", "check_only": check_only})))
    assert_rejected(reply, f"sdr/cmd/record {directory[:20]!r}", "cannot record IQ in ")
    assert recorder["record"].observe() == before


def _answer_within(stack: Stack, key: str, body: dict, mtype: str, seconds: float):
    """The answer, or an AssertionError if none came within `seconds`."""
    items = list(stack.t.get(key, pack(env(mtype, body)), seconds))
    assert items, f"{key}: no answer within {seconds} s"
    return one_answer(key, body, items)


def test_no_service_died(mount_stack, sim_stack, sdr_stack, eph_stack, agent_stack):
    for stack in (mount_stack, sim_stack, sdr_stack, eph_stack, agent_stack):
        stack.alive()


# =============================================================== the counts

# Every request of the subject registry, and each wildcard queryable's unknown verbs ("mount/cmd/*": an
# unknown verb gets a clear reply): the handlers that must each get MIN_CASES requests.
HANDLERS = [s.key for s in SUBJECTS if s.is_request] + sorted(
    {s.declared_on.replace("**", "<unknown>") for s in SUBJECTS if s.declared_on})


def test_every_handler_saw_enough_cases(request):
    """The last test: each handler above got MIN_CASES requests, and no rejected mount command
    moved the dish (the counts are those of this run)."""
    ran = {item.originalname for item in request.session.items if item.module is request.module}
    missing = sorted(n for n, f in globals().items() if n.startswith("test_") and hasattr(f, "hypothesis")
                     and n not in ran)
    if missing:
        pytest.skip(f"counts only over the whole module; not selected: {', '.join(missing)}")
    handlers = HANDLERS
    short = {h: CASES[h] for h in handlers if CASES[h] < MIN_CASES}
    assert not short, f"handlers with fewer than {MIN_CASES} cases: {short}"
    assert not set(CASES) - set(handlers) - {f"{s}/state" for s in STACK_OF} - {"shared.protocol.schema.decode"}, CASES
    few = {s: CASES[f"{s}/state"] for s in STACK_OF if CASES[f"{s}/state"] < MIN_CASES // 8}
    assert not few, f"state queryables with fewer than {MIN_CASES // 8} cases: {few}"
    assert REJECTED_MOUNT[0] >= MIN_CASES
    assert MOVED_ON_REJECTION[0] == 0, f"{MOVED_ON_REJECTION[0]} rejected mount commands moved the dish"
    print(f"\nfuzz cases: {', '.join(f'{h} {CASES[h]}' for h in handlers)}; rejected mount commands checked "
          f"{REJECTED_MOUNT[0]}, moved the dish {MOVED_ON_REJECTION[0]}")  # shown with -s
