"""The subject registry (shared.protocol.subjects): every key the code builds is in it, each of its keys is a
shared.protocol.keys key, its import-time checks refuse a bad table, and docs/PROTOCOL.md section 4 is
generated from it.  No network; files are written only under tmp_path."""

from __future__ import annotations

import ast
import re
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from shared.protocol import keys as K
from shared.protocol import subjects as S
from shared.protocol.keys import Keys
from shared.protocol.messages import (AgentStep, Command, DwellRequest, HwEmpty, MountGoto, MountState, Reply, ServiceState,
                             SnrMeasurement)
from shared.protocol.schema import MESSAGES, Message, SchemaError
from shared.protocol.subjects import QoS, Subject, SubjectError, subject_for

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "PROTOCOL.md"
SITE = "kmitl-1"
REGENERATE = "run `python -m shared.protocol.subjects --write docs/PROTOCOL.md`"


# =============================================================== the doc

def test_protocol_tables_are_the_generated_ones():
    text = DOC.read_text(encoding="utf-8")
    assert S.update_doc(text) == text, (
        f"docs/PROTOCOL.md section 4 differs from shared/protocol/subjects.py; {REGENERATE}")


def test_every_subject_is_in_the_tables_once():
    md = S.markdown()
    for s in S.SUBJECTS:
        assert md.count(f"| `<p>/{s.key}` |") == 1, s.key
    for title, _ in S.GROUPS:
        assert f"### {title}\n" in md


def test_update_doc_needs_a_block_for_every_table():
    with pytest.raises(SubjectError, match="no block for the Mount table"):
        S.update_doc("# Protocol\n\nno tables here\n")


def test_update_doc_rewrites_a_stale_block_and_keeps_the_prose():
    text = DOC.read_text(encoding="utf-8")
    stale = text.replace("| `<p>/mount/cmd/home` |", "| `<p>/mount/cmd/hone` |")
    assert stale != text
    assert S.update_doc(stale) == text


def test_main_checks_and_writes_only_the_file_it_is_given(tmp_path, capsys):
    doc = tmp_path / "PROTOCOL.md"
    doc.write_text(DOC.read_text(encoding="utf-8").replace("on parking, or on demand", "hourly"), encoding="utf-8")
    assert S.main(["--check", str(doc)]) == 1
    assert "--write" in capsys.readouterr().err
    assert S.main(["--write", str(doc)]) == 0
    assert doc.read_text(encoding="utf-8") == DOC.read_text(encoding="utf-8")
    assert S.main(["--check", str(doc)]) == 0
    assert S.main([]) == 0
    assert capsys.readouterr().out == S.markdown()


# =============================================================== keys <-> subjects

def test_every_subject_key_is_a_shared_keys_key_that_resolves_back():
    for s in S.SUBJECTS:
        examples = s.examples(SITE)
        assert examples
        for key in examples:
            parts = K.parse(key)
            assert key.startswith(f"beamlock/{SITE}/")
            assert s.direction in S._KIND_DIRECTIONS[parts.kind]
            assert subject_for(key) is s, (key, s.key)


def test_placeholders_cover_every_service_process_and_not_the_cli():
    k = Keys(SITE)
    for service in S.SERVICE_PROCESSES:
        assert subject_for(k.state(service)).key == "<service>/state"
        assert subject_for(k.alive(service, "host-1.42")).key == "alive/<service>/<instance>"
    assert subject_for(k.state("cli")) is None
    assert subject_for(k.alive("cli", "x")) is None


@pytest.mark.parametrize("key", [
    "beamlock/kmitl/mount/cmd/warp",  # an unknown verb: the mount answers it, the registry does not know it
    "beamlock/kmitl/mount/tm/nope",
    "beamlock/kmitl/viewer/tm/frame",
    "beamlock/kmitl/sim/hw/mount/spin",
    "beamlock/kmitl/mount/cmd/*",  # wildcards are not concrete keys
    "beamlock/kmitl/*/state",
    "beamlock/**",
    "beamlock/kmitl/moon/state",
    "beamlock/kmitl/mount/state/extra",
    "not/a/beamlock/key",
    "",
])
def test_unknown_or_malformed_keys_have_no_subject(key):
    assert subject_for(key) is None
    assert S.request_types(key) is None and S.reply_types(key) is None and S.telemetry_type(key) is None


def test_the_same_key_on_another_site_is_the_same_subject():
    assert subject_for(Keys("a").cmd("mount", "goto")) is subject_for(Keys("b-2").cmd("mount", "goto"))


# The code builds keys with literal arguments (`keys.cmd("mount", "stop")`) or through small helpers
# that fix the service (`self._command("goto", ...)` in the agent's telescope).  Both are scanned.
_LITERAL = r"""\s*["']([A-Za-z0-9_.-]+)["']\s*"""
_TWO = re.compile(r"\.(cmd|query|tm|hw)\(" + _LITERAL + "," + _LITERAL + r"\)")
_STATE = re.compile(r"\.state\(" + _LITERAL + r"\)")
_ALIVE = re.compile(r"\.alive\(" + _LITERAL + ",")
_CMD_ALL = re.compile(r"\.(?:cmd_all|serve_verbs)\(" + _LITERAL)
# file (relative to the repository) -> (pattern, how a match becomes a key)
_HELPERS = {
    "agent_svc/telescope.py": (re.compile(r"self\._command\(" + _LITERAL + ","), lambda k, m: k.cmd("mount", m[0])),
    "mount_svc/drivers/sim.py": (re.compile(r"self\._call\(" + _LITERAL + r"[,)]"), lambda k, m: k.hw("mount", m[0])),
    "viewer_svc/control.py": (re.compile(r"self\._request\(" + _LITERAL + "," + _LITERAL + ","),
                              lambda k, m: k.cmd(m[0], m[1])),
}
_SKIP_DIRS = {"tests", "docs", "build", "dist", "node_modules", "runs", "sessions", "models", "__pycache__"}


def _code_files():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if any(part.startswith(".") or part in _SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]):
            continue
        if rel.as_posix() in ("shared/protocol/keys.py", "shared/protocol/subjects.py"):
            continue
        yield rel, path.read_text(encoding="utf-8", errors="replace")


def _keys_the_code_builds() -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """({concrete key: [where]}, {service with a cmd/* queryable: [where]})."""
    k = Keys(SITE)
    built: dict[str, list[str]] = {}
    wild: dict[str, list[str]] = {}
    for rel, text in _code_files():
        found: list[tuple[str, str]] = []
        for m in _TWO.finditer(text):
            method, a, b = m.groups()
            if method == "hw" or a in K.SERVICES:
                found.append((getattr(k, method)(a, b), m.group(0)))
        for m in _STATE.finditer(text):
            if m[1] in K.SERVICES:
                found.append((k.state(m[1]), m.group(0)))
        for m in _ALIVE.finditer(text):
            if m[1] in K.SERVICES:
                found.append((k.alive(m[1], S.EXAMPLE_CHUNK), m.group(0)))
        if rel.as_posix() in _HELPERS:
            pattern, make = _HELPERS[rel.as_posix()]
            found += [(make(k, m.groups()), m.group(0)) for m in pattern.finditer(text)]
        for key, call in found:
            built.setdefault(key, []).append(f"{rel}: {call}")
        for m in _CMD_ALL.finditer(text):
            wild.setdefault(m[1], []).append(f"{rel}: {m.group(0)}")
    return built, wild


def test_every_key_the_code_builds_has_a_subject():
    built, _ = _keys_the_code_builds()
    assert len(built) >= 15, f"the scan found only {sorted(built)}: has the key builder's API changed?"
    missing = {key: where for key, where in built.items() if subject_for(key) is None}
    assert not missing, ("keys built in the code that shared/protocol/subjects.py does not declare (add a Subject, then "
                         f"{REGENERATE}): {missing}")


def test_every_wildcard_command_queryable_is_declared_in_the_registry():
    _, wild = _keys_the_code_builds()
    assert wild, "the scan found no cmd_all(...) queryable"
    declared = {s.declared_on for s in S.SUBJECTS}
    for service, where in wild.items():
        assert f"{service}/cmd/**" in declared, (service, where)
        assert any(s.declared_on == f"{service}/cmd/**" for s in S.SUBJECTS if s.service == service)


def test_every_registered_message_type_travels_on_some_key():
    carried = {t for s in S.SUBJECTS for t in (*s.payload, *s.replies)}
    orphans = sorted(name for name, cls in MESSAGES.items() if cls not in carried)
    assert not orphans, f"message types no subject carries: {orphans}"


# =============================================================== what the bus asks

def test_helpers_for_the_bus():
    k = Keys(SITE)
    assert S.telemetry_type(k.tm("mount", "state")) is MountState
    assert S.telemetry_type(k.tm("agent", "step")) is AgentStep
    assert S.telemetry_type(k.cmd("mount", "goto")) is None
    assert S.request_types(k.cmd("mount", "goto")) == (MountGoto,)
    assert S.request_types(k.tm("mount", "state")) is None
    assert S.request_types(k.state("agent")) == ()
    assert S.reply_types(k.cmd("sdr", "dwell")) == (SnrMeasurement, Reply)
    assert S.reply_types(k.cmd("mount", "stop")) == (Reply,)
    assert S.reply_types(k.state("sim")) == (ServiceState, Reply)
    assert S.reply_types(k.hw("mount", "stop")) == (HwEmpty, Reply)


@pytest.mark.parametrize("key,optional", [
    (Keys(SITE).cmd("agent", "stop"), True), (Keys(SITE).cmd("sdr", "reset"), True),
    (Keys(SITE).query("trainer", "models"), True), (Keys(SITE).state("mount"), True),
    (Keys(SITE).hw("mount", "read"), True), (Keys(SITE).hw("mount", "stop"), True),
    (Keys(SITE).cmd("mount", "goto"), False), (Keys(SITE).cmd("mount", "stop"), False),
    (Keys(SITE).cmd("sdr", "dwell"), False), (Keys(SITE).query("trainer", "model"), False),
])
def test_which_requests_may_carry_no_payload(key, optional):
    assert subject_for(key).payload_optional is optional
    assert subject_for(key).accepts(None) is optional


def test_check_request_names_the_type_the_key_takes():
    goto = subject_for(Keys(SITE).cmd("mount", "goto"))
    goto.check_request(MountGoto(commander="t", x_deg=1.0, y_deg=2.0))
    with pytest.raises(SchemaError, match="mount.goto payload is required"):
        goto.check_request(None)
    with pytest.raises(SchemaError, match="needs a mount.goto message, got a command"):
        goto.check_request(Command(commander="t"))
    stop = subject_for(Keys(SITE).cmd("agent", "stop"))
    stop.check_request(None)
    stop.check_request(Command(commander="t"))
    with pytest.raises(SchemaError, match="needs a command message or none, got a sdr.dwell"):
        stop.check_request(DwellRequest(duration_s=1.0))
    state = subject_for(Keys(SITE).state("mount"))
    state.check_request(None)
    with pytest.raises(SchemaError, match="takes no payload"):
        state.check_request(Command(commander="t"))


def test_check_reply_and_telemetry():
    dwell = subject_for(Keys(SITE).cmd("sdr", "dwell"))
    dwell.check_reply(Reply(accepted=False, reason="no"))
    with pytest.raises(SchemaError, match="expected sdr.snr or reply, got command"):
        dwell.check_reply(Command(commander="t"))
    tm = subject_for(Keys(SITE).tm("sdr", "snr"))
    with pytest.raises(SchemaError, match="publishes sdr.snr"):
        tm.check_telemetry(Reply(accepted=True))


def test_qos_is_a_known_zenoh_setting():
    for s in S.SUBJECTS:
        assert s.qos.congestion in S.CONGESTION and s.qos.priority in S.PRIORITIES
    # Telemetry is dropped under congestion (a cut-off subscriber must not stall the publishers);
    # requests are not telemetry and keep Zenoh's BLOCK.
    assert all(s.qos.congestion == "drop" for s in S.SUBJECTS if s.direction == "telemetry")
    assert all(s.qos.congestion == "block" for s in S.SUBJECTS if s.direction != "telemetry")


# =============================================================== the import-time checks

GOOD = Subject("mount/cmd/goto", "command", payload=(MountGoto,), replies=(Reply,), owner="mount",
               used_by="agent", rate="per move")


def test_check_accepts_the_real_table_and_a_good_one():
    S._check(S.SUBJECTS)
    S._check((GOOD,))


def test_check_rejects_a_key_declared_twice():
    with pytest.raises(SubjectError, match="mount/cmd/goto: declared twice"):
        S._check((GOOD, replace(GOOD, rate="twice")))


def test_check_rejects_a_key_a_placeholder_already_covers():
    state = next(s for s in S.SUBJECTS if s.key == "<service>/state")
    with pytest.raises(SubjectError, match="declared twice"):
        S._check((state, replace(state, key="mount/state")))


def test_check_rejects_an_unregistered_message_type():
    class NotRegistered(Message):  # a Message, but never declared with @message
        x: float = 0.0

    with pytest.raises(SubjectError, match="'NotRegistered' is not registered in shared.protocol.schema.MESSAGES"):
        S._check((replace(GOOD, payload=(NotRegistered,)),))
    with pytest.raises(SubjectError, match="not registered"):
        S._check((replace(GOOD, replies=(dict,)),))


@pytest.mark.parametrize("change,why", [
    (dict(direction="publish"), "direction 'publish' is not one of"),
    (dict(direction="telemetry"), "a cmd key cannot be telemetry"),
    (dict(key="mount/cmd/goto/far"), "not a shared.protocol.keys key"),
    (dict(key="moon/cmd/goto"), "not a shared.protocol.keys key"),
    (dict(key="<planet>/state"), "unknown placeholder"),
    (dict(replies=()), "needs its typed answer"),
    (dict(payload=()), "payload_optional=True"),
    (dict(qos=QoS(congestion="sometimes")), "bad QoS"),
    (dict(qos=QoS(priority="urgent")), "bad QoS"),
    (dict(used_by=""), "used_by is empty"),
    (dict(rate="fast\nslow"), "one line"),
    (dict(declared_on="sdr/cmd/*"), "does not cover the key"),
    (dict(reject_note=" when it feels like it"), "reject_note"),
])
def test_check_rejects_a_bad_subject(change, why):
    with pytest.raises(SubjectError, match=re.escape(why)):
        S._check((replace(GOOD, **change),))


def test_check_rejects_bad_telemetry_and_liveliness():
    tm = Subject("mount/tm/state", "telemetry", payload=(MountState,), owner="m", used_by="u", rate="r")
    S._check((tm,))
    with pytest.raises(SubjectError, match="exactly one payload type"):
        S._check((replace(tm, replies=(Reply,)),))
    alive = Subject("alive/<service>/<instance>", "liveliness", owner="o", used_by="u", rate="r")
    S._check((alive,))
    with pytest.raises(SubjectError, match="carries no payload"):
        S._check((replace(alive, payload=(Command,)),))


# =============================================================== layering

def test_the_registry_imports_only_the_vocabulary_and_the_stdlib():
    tree = ast.parse((ROOT / "shared" / "protocol" / "subjects.py").read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
    allowed = {"shared.protocol", "shared.protocol.keys", "shared.protocol.messages", "shared.protocol.schema", "__future__"}
    outside = sorted(m for m in imported if m not in allowed and m.split(".")[0] not in sys.stdlib_module_names)
    assert not outside, outside
