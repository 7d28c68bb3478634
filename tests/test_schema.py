"""Unit tests of the bus contract: key expressions (shared.protocol.keys), the envelope and
field validation (shared.protocol.schema) and the message declarations (shared.protocol.messages)."""

from __future__ import annotations

import math

import msgpack
import pytest

from shared.protocol import keys as K
from shared.protocol.keys import KeyError_, KeyParts, Keys, parse
from shared.protocol.states import MountFault
from shared.protocol.messages import (INPUT_MAP_BYTES, IQ_LEN, NOTE_LEN, PATH_LEN, REASON_LEN, TIMES_LEN, AgentStart, JobAccepted, MountFaulted,
                             AgentStep, Command, DwellRequest, HwIq, ModelBlob, MountGoto, MountState, Position,
                             PositionQuery, Reply, SnrMeasurement)
from shared.fields import MAX_ITEMS, MAX_MAP_BYTES, MAX_MAP_DEPTH, MAX_STR_LEN, limits
from shared.protocol.schema import (MAX_PAYLOAD_BYTES, MAX_SRC_LEN, MAX_UNPACK_ARRAY_LEN, MAX_UNPACK_MAP_LEN, MESSAGES,
                                    SCHEMA_VERSION, SchemaError, decode, decode_raw, encode)

SITE = "kmitl-1"


# =============================================================== keys

@pytest.fixture
def keys():
    return Keys(SITE)


def test_every_builder_parses_back_to_its_parts(keys):
    cases = [
        (keys.cmd("mount", "goto"), KeyParts(SITE, "mount", "cmd", "goto")),
        (keys.cmd("agent", "stop"), KeyParts(SITE, "agent", "cmd", "stop")),
        (keys.query("ephemeris", "position"), KeyParts(SITE, "ephemeris", "query", "position")),
        (keys.tm("sdr", "snr"), KeyParts(SITE, "sdr", "tm", "snr")),
        (keys.state("agent"), KeyParts(SITE, "agent", "state", "")),
        (keys.hw("mount", "goto"), KeyParts(SITE, "sim", "hw", "mount/goto")),
        (keys.hw("sdr", "iq"), KeyParts(SITE, "sim", "hw", "sdr/iq")),
        (keys.alive("sim", "host-1.42"), KeyParts(SITE, "sim", "alive", "host-1.42")),
    ]
    for key, parts in cases:
        assert key.startswith(f"beamlock/{SITE}/")
        assert parse(key) == parts


@pytest.mark.parametrize("service", K.SERVICES)
def test_every_service_has_parseable_keys(keys, service):
    assert parse(keys.state(service)).service == service
    assert parse(keys.tm(service, "x")).service == service
    assert parse(keys.alive(service, "i")).kind == "alive"


def test_a_command_key_names_its_senders_login(keys):
    key = keys.cmd("mount", "goto", "agent")
    assert key == f"beamlock/{SITE}/mount/cmd/goto/by/agent" == K.signed(keys.cmd("mount", "goto"), "agent")
    assert parse(key) == K.KeyParts(SITE, "mount", "cmd", "goto", "agent")
    assert parse(keys.cmd("mount", "goto")).by == ""
    assert K.command_queryable(keys.cmd("sim", "load")) == f"beamlock/{SITE}/sim/cmd/load/**"
    assert K.command_queryable(keys.cmd_all("mount")) == keys.cmd_all("mount")
    assert K.intersects(keys.cmd_all("mount"), key) and K.intersects(keys.cmd_all("mount"), keys.cmd("mount", "goto"))


def test_wildcards_are_scoped_by_site(keys):
    assert keys.cmd_all("mount") == f"beamlock/{SITE}/mount/cmd/**"  # every verb, each by/<login>
    assert keys.query_all("sdr") == f"beamlock/{SITE}/sdr/query/*"
    assert keys.hw_all() == f"beamlock/{SITE}/sim/hw/**"
    assert keys.alive_all() == f"beamlock/{SITE}/alive/**"
    assert keys.everything() == f"beamlock/{SITE}/**"
    assert K.all_sites() == "beamlock/**"
    assert K.alive_everywhere() == "beamlock/*/alive/**"


@pytest.mark.parametrize("site", ["", "a/b", "a b", "a*", "$x", "a#b"])
def test_bad_site_is_rejected_naming_the_site(site):
    with pytest.raises(KeyError_, match="site"):
        Keys(site)


@pytest.mark.parametrize("verb", ["", "go/to", "go to", "*", "**", "a?b"])
def test_bad_verb_is_rejected_naming_the_verb(keys, verb):
    with pytest.raises(KeyError_, match="verb"):
        keys.cmd("mount", verb)
    with pytest.raises(KeyError_, match="verb"):
        keys.hw("mount", verb)


def test_bad_chunks_in_other_builders_name_the_part(keys):
    with pytest.raises(KeyError_, match="topic"):
        keys.tm("sdr", "a/b")
    with pytest.raises(KeyError_, match="query"):
        keys.query("ephemeris", "")
    with pytest.raises(KeyError_, match="device"):
        keys.hw("mo unt", "goto")
    with pytest.raises(KeyError_, match="instance"):
        keys.alive("sim", "a/b")


def test_chunk_with_trailing_newline_is_rejected(keys):
    with pytest.raises(KeyError_):
        keys.cmd("mount", "goto\n")


@pytest.mark.parametrize("service", ["nosuch", "Mount", "", "mount/cmd"])
def test_unknown_service_is_rejected(keys, service):
    with pytest.raises(KeyError_, match="unknown service"):
        keys.cmd(service, "goto")
    with pytest.raises(KeyError_, match="unknown service"):
        keys.alive(service, "x")


@pytest.mark.parametrize("key, why", [
    ("foo/kmitl/mount/state", "not a beamlock key"),
    ("beamlock/kmitl", "not a beamlock key"),
    ("beamlock", "not a beamlock key"),
    ("zenoh/kmitl/mount/cmd/goto", "not a beamlock key"),
    ("beamlock/si te/mount/state", "site"),
    ("beamlock//mount/state", "site"),
    ("beamlock/kmitl/nosuch/state", "unknown service"),
    ("beamlock/kmitl/mount/bogus/x", "unknown key kind"),
    ("beamlock/kmitl/mount/cmd", "exactly one name"),
    ("beamlock/kmitl/mount/cmd/a/b", "exactly one name"),
    ("beamlock/kmitl/mount/cmd/goto/by", "by/<login>"),
    ("beamlock/kmitl/mount/cmd/goto/from/agent", "by/<login>"),
    ("beamlock/kmitl/mount/cmd/goto/by/a b", "login"),
    ("beamlock/kmitl/mount/query/position/by/agent", "exactly one name"),
    ("beamlock/kmitl/mount/cmd/go to", "cmd"),
    ("beamlock/kmitl/mount/cmd/*", "cmd"),
    ("beamlock/kmitl/mount/state/extra", "no suffix"),
    ("beamlock/kmitl/sim/hw/mount", "hw key"),
    ("beamlock/kmitl/alive/mount", "liveliness key"),
    ("beamlock/kmitl/alive/nosuch/i", "unknown service"),
])
def test_parse_rejects_bad_keys_naming_the_problem(key, why):
    with pytest.raises(KeyError_, match=why):
        parse(key)


def test_key_error_is_a_value_error():
    assert issubclass(KeyError_, ValueError)


# =============================================================== round trips

ROUND_TRIP = [
    MountGoto(commander="agent", x_deg=21.86, y_deg=-16.28, cmd_id=7),
    MountGoto(commander="cli", az_deg=125.0, el_deg=63.0, track=False),
    Command(commander="operator", reason="end of session", cmd_id=3),
    Reply(accepted=False, reason="below the elevation limit", cmd_id=3),
    Reply(accepted=True, reason="job 7 runs on w1", data=JobAccepted(job_id="7", worker="w1")),
    Reply(accepted=False, reason="mount is in FAULT", data=MountFaulted(fault=MountFault.LINK)),
    DwellRequest(duration_s=1.0, dwell_id=12, label="scan"),
    SnrMeasurement(dwell_id=12, label="aim", t_start=100.0, t_end=101.0, snr_db=-math.inf,
                   snr_linear=0.0, carrier_power=-1e-3, noise_power=1.0, n_samples=2048),
    MountState(state="TRACKING", reason="", commanded_x_deg=1.0, commanded_y_deg=2.0, measured_x_deg=1.0,
               measured_y_deg=2.0, measured_az_deg=30.0, measured_el_deg=80.0, arrived=True, cmd_id=1,
               commander="agent", hw_t=5.0),
    PositionQuery(target={"kind": "catalog", "name": "M33"}, times=[1.0, 2.0, 3.5]),
    Position(target="M33", times=[1.0], ra_deg=None, dec_deg=None, az_deg=[61.9], el_deg=[34.5],
             x_deg=[46.6], y_deg=[34.4], above_limit=[True], el_limit_deg=10.0),
    HwIq(t_start=0.0, t_end=1.0, sample_rate_hz=1e6, carrier_bin=256, iq=bytes(range(256)) * 4),
]


@pytest.mark.parametrize("msg", ROUND_TRIP, ids=lambda m: m.TYPE)
def test_encode_decode_round_trip(msg):
    payload = encode(msg, src="test-src", seq=42, t=1755781200.25)
    env, back = decode(payload)
    assert (env.type, env.src, env.seq, env.t, env.v) == (msg.TYPE, "test-src", 42, 1755781200.25, SCHEMA_VERSION)
    assert type(back) is type(msg)
    assert back == msg
    # and with the expected type named
    assert decode(payload, expect=type(msg))[1] == msg


@pytest.mark.parametrize("msg", ROUND_TRIP, ids=lambda m: m.TYPE)
def test_the_wire_is_what_the_msgpack_package_packs(msg):
    # msgspec encodes the Struct; a peer with only the msgpack package must read and write the same bytes.
    envelope = {"v": SCHEMA_VERSION, "type": msg.TYPE, "t": 1755781200.25, "src": "test-src", "seq": 42,
                "body": msg.to_body()}
    assert encode(msg, src="test-src", seq=42, t=1755781200.25) == msgpack.packb(envelope, use_bin_type=True)


def test_numpy_scalars_in_a_body_travel_as_numbers_and_other_objects_are_refused():
    import numpy as np

    goto = MountGoto(commander="agent", x_deg=np.float64(21.5), y_deg=np.float64(-16.25), cmd_id=np.int64(7))
    assert decode(encode(goto, src="a/b", seq=1, t=1.0))[1] == MountGoto(commander="agent", x_deg=21.5,
                                                                          y_deg=-16.25, cmd_id=7)
    with pytest.raises(TypeError, match="cannot encode a object"):
        encode(Reply(accepted=True, reason=object()), src="a/b", seq=1, t=1.0)


def test_round_trip_restores_the_declared_types():
    # An int on the wire for a float field comes back as a float.
    env, back = decode(wire("sdr.dwell", {"duration_s": 2}))
    assert isinstance(back.duration_s, float) and back.duration_s == 2.0
    assert isinstance(back.dwell_id, int) and back.label == ""


def test_validate_checks_a_locally_built_message():
    assert DwellRequest(duration_s=1.0).validate() == DwellRequest(duration_s=1.0)
    with pytest.raises(SchemaError, match="duration_s"):
        DwellRequest(duration_s=0.0).validate()


# =============================================================== rejected payloads

def wire(type_: str, body, /, **envelope) -> bytes:
    obj = {"v": SCHEMA_VERSION, "type": type_, "t": 1.0, "src": "test", "seq": 1, "body": body}
    obj.update(envelope)
    for k in [k for k, v in obj.items() if v is _DROP]:
        del obj[k]
    return msgpack.packb(obj, use_bin_type=True)


_DROP = object()


def rejects(payload: bytes, *words: str, expect=None) -> str:
    with pytest.raises(SchemaError) as info:
        decode(payload, expect=expect)
    text = str(info.value)
    for w in words:
        assert w in text, f"{w!r} not in {text!r}"
    return text


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x92\x01", b"not msgpack at all \xff\xfe"])
def test_not_msgpack(payload):
    rejects(payload)


def test_valid_msgpack_that_is_not_a_map():
    rejects(msgpack.packb([1, 2, 3]), "envelope", "map", "list")
    rejects(msgpack.packb("hello"), "envelope", "map")


@pytest.mark.parametrize("field", ["v", "type", "t", "src", "seq", "body"])
def test_missing_envelope_field(field):
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, **{field: _DROP}), "envelope", "missing", repr(field))


def test_unknown_envelope_field():
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, extra=1), "envelope", "unknown", "'extra'")


@pytest.mark.parametrize("version", [0, 1, SCHEMA_VERSION + 1, "2"])
def test_wrong_schema_version(version):
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, v=version), "'v'", "version")


def test_boolean_schema_version_is_rejected():
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, v=True), "'v'")


@pytest.mark.parametrize("field, value", [("type", 5), ("src", None), ("seq", "1"), ("seq", True),
                                          ("t", "now"), ("t", True)])
def test_wrong_envelope_field_type(field, value):
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, **{field: value}), "envelope", repr(field))


@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf])
def test_non_finite_envelope_time(t):
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, t=t), "'t'", "finite")


def test_unknown_message_type():
    rejects(wire("mount.teleport", {}), "unknown message type", "mount.teleport")
    assert "mount.teleport" not in MESSAGES


def test_body_that_is_not_a_map():
    rejects(wire("sdr.dwell", [1.0]), "sdr.dwell", "body", "map")


def test_unknown_body_field():
    rejects(wire("sdr.dwell", {"duration_s": 1.0, "durration_s": 2.0}), "sdr.dwell", "unknown", "'durration_s'")


def test_missing_body_field():
    rejects(wire("sdr.dwell", {"dwell_id": 3}), "sdr.dwell", "missing", "'duration_s'")
    rejects(wire("mount.goto", {"x_deg": 1.0, "y_deg": 2.0}), "mount.goto", "missing", "'commander'")


@pytest.mark.parametrize("value, words", [
    ("1.0", ("number", "str")),
    (True, ("number", "bool")),
    (False, ("number", "bool")),
    (None, ("number",)),
    ([1.0], ("number",)),
])
def test_wrong_type_for_a_number(value, words):
    rejects(wire("sdr.dwell", {"duration_s": value}), "sdr.dwell", "'duration_s'", *words)


def test_wrong_types_for_other_fields():
    rejects(wire("sdr.dwell", {"duration_s": 1.0, "label": 5}), "'label'", "string")
    rejects(wire("sdr.dwell", {"duration_s": 1.0, "dwell_id": 1.5}), "'dwell_id'", "integer")
    rejects(wire("reply", {"accepted": 1}), "'accepted'", "true or false")
    rejects(wire("reply", {"accepted": True, "data": [1]}), "'data'", "map")  # a typed answer is a map
    rejects(wire("sim.hw_iq", {"t_start": 0.0, "t_end": 1.0, "sample_rate_hz": 1e6, "carrier_bin": 1,
                               "iq": "abc"}), "'iq'", "bytes")
    rejects(wire("ephemeris.position_query", {"target": {}, "times": 1.0}), "'times'", "list")
    rejects(wire("ephemeris.position_query", {"target": {}, "times": [1.0, "x"]}), "'times[1]'", "number")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_value_for_a_finite_field(value):
    rejects(wire("sdr.dwell", {"duration_s": value}), "'duration_s'", "finite")
    rejects(wire("mount.goto", {"commander": "a", "x_deg": value, "y_deg": 0.0}), "'x_deg'", "finite")


def test_non_finite_allowed_where_declared():
    # snr_db of a dwell with no carrier may be -inf; the field is declared finite=False.
    body = SnrMeasurement(dwell_id=0, label="", t_start=0.0, t_end=1.0, snr_db=-math.inf, snr_linear=0.0,
                          carrier_power=0.0, noise_power=1.0, n_samples=16).to_body()
    assert decode(wire("sdr.snr", body))[1].snr_db == -math.inf
    body["noise_power"] = math.nan
    rejects(wire("sdr.snr", body), "'noise_power'", "finite")


@pytest.mark.parametrize("value", [-1, 0.0, 1e-4, 3600.5, 1e9])
def test_out_of_range_value(value):
    text = rejects(wire("sdr.dwell", {"duration_s": value}), "sdr.dwell", "'duration_s'", "out of range")
    assert "3600" in text


def test_out_of_range_other_fields():
    rejects(wire("sdr.dwell", {"duration_s": 1.0, "dwell_id": -1}), "'dwell_id'", "out of range")
    rejects(wire("mount.goto", {"commander": "a", "az_deg": 10.0, "el_deg": 91.0}), "'el_deg'", "out of range")
    rejects(wire("agent.step", {**_agent_step_body(), "phase": "DANCING"}), "'phase'", "DANCING")


def _agent_step_body() -> dict:
    return AgentStep(session_id="s", step=0, phase="TRACK", t=0.0, scan_x_deg=[0.0], scan_y_deg=[0.0],
                     scan_snr_db=[0.0], scan_radius_deg=1.0, aim_cmd_x_deg=0.0, aim_cmd_y_deg=0.0,
                     aim_x_deg=0.0, aim_y_deg=0.0, aim_snr_db=0.0, est_x_deg=0.0, est_y_deg=0.0).to_body()


@pytest.mark.parametrize("body", [
    {"commander": "a", "x_deg": 1.0, "y_deg": 2.0, "az_deg": 3.0, "el_deg": 40.0},   # both pairs
    {"commander": "a"},                                                              # neither
    {"commander": "a", "x_deg": 1.0},                                                # half a pair
    {"commander": "a", "x_deg": 1.0, "el_deg": 40.0},                                # mixed halves
    {"commander": "a", "x_deg": 1.0, "y_deg": 2.0, "az_deg": 3.0},                   # pair and a half
])
def test_mount_goto_needs_exactly_one_pair(body):
    rejects(wire("mount.goto", body), "mount.goto", "x_deg", "az_deg")


def test_mount_goto_with_one_pair_is_accepted():
    assert decode(wire("mount.goto", {"commander": "a", "x_deg": 1.0, "y_deg": 2.0}))[1].x_deg == 1.0
    assert decode(wire("mount.goto", {"commander": "a", "az_deg": 1.0, "el_deg": 2.0,
                                      "x_deg": None, "y_deg": None}))[1].el_deg == 2.0


def test_position_query_checks_its_times():
    rejects(wire("ephemeris.position_query", {"target": {"kind": "catalog"}, "times": []}), "'times'", "empty")


def test_decode_expect_rejects_another_type():
    payload = encode(DwellRequest(duration_s=1.0), src="a", seq=1, t=2.0)
    rejects(payload, "mount.goto", "sdr.dwell", expect=MountGoto)
    assert isinstance(decode(payload, expect=DwellRequest)[1], DwellRequest)


def test_decode_raw_checks_only_the_envelope():
    env, body = decode_raw(wire("sdr.dwell", {"duration_s": -5.0, "junk": 1}))
    assert env.type == "sdr.dwell" and body == {"duration_s": -5.0, "junk": 1}


def test_schema_error_is_a_value_error():
    assert issubclass(SchemaError, ValueError)


# =============================================================== length and size limits

def test_a_string_over_its_limit_is_refused_naming_the_field_and_the_limit():
    assert decode(wire("sdr.dwell", {"duration_s": 1.0, "label": "x" * MAX_STR_LEN}))[1].label == "x" * MAX_STR_LEN
    rejects(wire("sdr.dwell", {"duration_s": 1.0, "label": "x" * (MAX_STR_LEN + 1)}), "sdr.dwell", "'label'",
            f"{MAX_STR_LEN + 1} characters long", f"the limit is {MAX_STR_LEN}")
    # characters, not bytes
    assert decode(wire("sdr.dwell", {"duration_s": 1.0, "label": "é" * MAX_STR_LEN}))[1].label == "é" * MAX_STR_LEN


@pytest.mark.parametrize("type_, body", [
    ("mount.goto", {"commander": "x" * 1_000_000, "x_deg": 1.0, "y_deg": 2.0}),
    ("command", {"commander": "x" * 1_000_000}),
])
def test_a_megabyte_commander_is_refused_and_the_reason_stays_short(type_, body):
    text = rejects(wire(type_, body), "'commander'", "1000000 characters long", f"the limit is {MAX_SRC_LEN}")
    assert len(text) < 200


@pytest.mark.parametrize("type_, body, field, limit", [
    ("agent.start", {"scenario": {}, "policy": "fit"}, "model", PATH_LEN),
    ("agent.start", {"scenario": {}, "policy": "fit"}, "record_path", PATH_LEN),
    ("agent.start", {"scenario": {}, "policy": "fit"}, "session_id", MAX_SRC_LEN),
    ("agent.model", {}, "model", PATH_LEN),
    ("reply", {"accepted": False}, "reason", REASON_LEN),
    ("command", {"commander": "a"}, "reason", NOTE_LEN),
    ("mount.goto", {"x_deg": 1.0, "y_deg": 2.0}, "commander", MAX_SRC_LEN),
])
def test_fields_that_carry_more_have_their_own_limits(type_, body, field, limit):
    assert getattr(decode(wire(type_, {**body, field: "p" * limit}))[1], field) == "p" * limit
    rejects(wire(type_, {**body, field: "p" * (limit + 1)}), f"'{field}'", f"the limit is {limit}")


def test_the_envelope_src_has_a_limit():
    assert decode(wire("sdr.dwell", {"duration_s": 1.0}, src="s" * MAX_SRC_LEN))[0].src == "s" * MAX_SRC_LEN
    rejects(wire("sdr.dwell", {"duration_s": 1.0}, src="s" * (MAX_SRC_LEN + 1)), "envelope", "'src'",
            f"{MAX_SRC_LEN + 1} characters long", f"the limit is {MAX_SRC_LEN}")


def test_a_payload_over_the_size_limit_is_refused_before_it_is_unpacked():
    text = rejects(b"\xc1" * (MAX_PAYLOAD_BYTES + 1), "payload", f"the limit is {MAX_PAYLOAD_BYTES} bytes")
    assert "msgpack" not in text


def test_the_largest_iq_block_the_configuration_allows_fits():
    from shared.config import ReceiverConfig

    most = limits(ReceiverConfig, "samples_per_dwell")["le"]
    assert IQ_LEN == 8 * most  # complex64
    block = HwIq(t_start=0.0, t_end=1.0, sample_rate_hz=1e6, carrier_bin=256, iq=bytes(IQ_LEN))
    payload = encode(block, src="sim/x", seq=1, t=1.0)
    assert len(payload) < MAX_PAYLOAD_BYTES // 2 + 1024
    assert len(decode(payload)[1].iq) == IQ_LEN
    body = {**block.to_body(), "iq": bytes(IQ_LEN + 1)}
    rejects(wire("sim.hw_iq", body), "'iq'", f"{IQ_LEN + 1} bytes long", f"the limit is {IQ_LEN} bytes")


def test_lists_have_a_limit_checked_before_their_entries():
    target = {"kind": "fixed", "az_deg": 1.0, "el_deg": 45.0}
    assert len(decode(wire("ephemeris.position_query", {"target": target, "times": [1.0] * TIMES_LEN}))[1].times) \
        == TIMES_LEN
    # entries that are not numbers: the length is what is refused, before any entry is looked at
    rejects(wire("ephemeris.position_query", {"target": target, "times": ["x"] * (TIMES_LEN + 1)}), "'times'",
            f"has {TIMES_LEN + 1} items; the limit is {TIMES_LEN}")
    body = {**_agent_step_body(), "scan_x_deg": [0.0] * (MAX_ITEMS + 1)}
    rejects(wire("agent.step", body), "'scan_x_deg'", f"the limit is {MAX_ITEMS}")


def test_maps_have_a_size_limit():
    start = {"policy": "fit"}
    rejects(wire("agent.start", {**start, "scenario": {"x": "y" * INPUT_MAP_BYTES}}), "'scenario'",
            f"larger than its limit of {INPUT_MAP_BYTES} bytes")
    rejects(wire("agent.start", {**start, "scenario": {"x": list(range(INPUT_MAP_BYTES))}}), "'scenario'", "limit")
    rejects(wire("agent.status", {**_agent_status_body(), "summary": {"x": "y" * MAX_MAP_BYTES}}), "'summary'",
            f"limit of {MAX_MAP_BYTES} bytes")
    deep: object = 1
    for _ in range(MAX_MAP_DEPTH + 1):
        deep = {"a": deep}
    rejects(wire("agent.status", {**_agent_status_body(), "summary": deep}), "'summary'",
            f"deeper than {MAX_MAP_DEPTH} levels")
    rejects(wire("agent.status", {**_agent_status_body(), "summary": {"a": [{b"key": 1}]}}), "'summary'",
            "key that is not a string")


def _agent_status_body() -> dict:
    return {"session_id": "s", "phase": "TRACK", "policy": "fit", "t": 1.0, "step": 3, "error_deg": None,
            "snr_db": None}


def test_a_replys_data_is_a_typed_answer_tagged_by_its_kind():
    body = {"accepted": True, "data": {"kind": "job_accepted", "job_id": "7", "worker": "w1"}}
    assert decode(wire("reply", body))[1].data == JobAccepted(job_id="7", worker="w1")
    rejects(wire("reply", {"accepted": True, "data": {"kind": "job_accepted", "job_id": "7"}}), "missing", "worker")
    rejects(wire("reply", {"accepted": True, "data": {"kind": "nope"}}), "'data.kind'", "nope")
    rejects(wire("reply", {"accepted": True, "data": {"job_id": "7", "worker": "w1"}}), "missing", "kind")
    rejects(wire("reply", {"accepted": True, "data": {"x": 1}}), "'data.kind'")
    rejects(wire("reply", {"accepted": True, "data": [1]}), "'data'")


def test_what_real_messages_carry_fits_their_limits():
    from pathlib import Path

    from shared.scenario import load_scenario
    from trainer_svc.registry import ModelRegistry

    root = Path(__file__).resolve().parents[1]
    for path in sorted((root / "scenarios").glob("*.toml")):
        scenario = load_scenario(path).to_dict()
        decode(encode(AgentStart(scenario=scenario, policy="fit", seed=1), src="cli/x", seq=1, t=1.0))
        assert len(msgpack.packb(scenario)) < INPUT_MAP_BYTES / 4, path.name  # room to grow
    registry = ModelRegistry()
    for name in registry.names():
        blob = ModelBlob(name=name, card=registry.card(name), weights=registry.weights(name))
        assert decode(encode(blob, src="trainer/x", seq=1, t=1.0))[1].card == blob.card
        assert len(blob.weights) < MAX_PAYLOAD_BYTES / 4


def test_an_integer_field_takes_a_signed_64_bit_integer_and_nothing_else():
    # A float is refused, integral or not: a 300-digit cmd_id echoed in the mount's rejection could
    # not be encoded (no answer at all); and msgpack's unsigned 64-bit integers beyond int64 too.
    goto = {"commander": "a", "x_deg": 1.0, "y_deg": 2.0}
    rejects(wire("mount.goto", {**goto, "cmd_id": 1e300}), "'cmd_id'", "must be an integer", "float")
    rejects(wire("mount.goto", {**goto, "cmd_id": 2.0 ** 60}), "'cmd_id'", "must be an integer")
    rejects(wire("mount.goto", {**goto, "cmd_id": 2 ** 63}), "'cmd_id'", "not a 64-bit integer")
    assert decode(wire("mount.goto", {**goto, "cmd_id": 2 ** 63 - 1}))[1].cmd_id == 2 ** 63 - 1


def test_error_texts_quote_only_a_short_piece_of_the_value():
    text = rejects(wire("sdr.dwell", {"duration_s": "9" * 1_000_000}), "'duration_s'", "number", "1000000 characters")
    assert len(text) < 300
    nested: object = True
    for _ in range(500):
        nested = [nested]
    assert len(rejects(wire("sdr.dwell", {"duration_s": nested}), "'duration_s'", "list of 1 item")) < 300
    text = rejects(wire("sdr.dwell", {"duration_s": 1.0, **{f"k{i}": i for i in range(10_000)}}), "unknown",
                   "and 9992 more")
    assert len(text) < 500
    assert len(rejects(wire("sdr.dwell", {"duration_s": 1.0}, **{f"x{i}": i for i in range(10_000)}),
                       "envelope", "unknown", "more")) < 500


def test_config_strings_have_the_default_limit_too():
    from shared.config import ConfigError, SiteConfig, build

    assert build(SiteConfig, {"name": "s" * MAX_STR_LEN}, "site").name == "s" * MAX_STR_LEN
    with pytest.raises(ConfigError, match=f"the limit is {MAX_STR_LEN}"):
        build(SiteConfig, {"name": "s" * (MAX_STR_LEN + 1)}, "site")


def test_huge_maps_and_lists_are_refused_while_unpacking():
    # Before any field is looked at: a million-key map would take half a second to build.
    rejects(wire("sdr.dwell", {f"k{i}": 0 for i in range(MAX_UNPACK_MAP_LEN + 1)}), "msgpack", "max_map_len")
    rejects(wire("sdr.dwell", {"duration_s": [0] * (MAX_UNPACK_ARRAY_LEN + 1)}), "msgpack", "max_array_len")


def test_a_message_read_from_a_service_state_keeps_its_own_fields_and_is_checked():
    from shared.protocol.messages import MountState

    st = MountState(state="IDLE", reason="r", commanded_x_deg=1.0, commanded_y_deg=2.0, measured_x_deg=1.0,
                    measured_y_deg=2.0, measured_az_deg=0.0, measured_el_deg=90.0, arrived=True, cmd_id=7,
                    commander="", hw_t=3.0)
    state = st.to_body() | {"tracking": False, "mount": {"driver": "sim"}}
    assert MountState.from_state(state) == st
    with pytest.raises(SchemaError, match="state"):
        MountState.from_state(state | {"state": "FLYING"})
    with pytest.raises(SchemaError, match="a state must be a map"):
        MountState.from_state([1, 2])


def _biggest(t):
    """A value of msgspec type `t` at every limit: strings of 4-byte characters, lists full, numbers
    at their bound (what shared.protocol.schema.max_payload_bytes must hold)."""
    import msgspec
    import msgspec.inspect as mi

    if isinstance(t, mi.Metadata):
        return {"k": "x" * (t.extra["max_bytes"] - 16)} if "max_bytes" in (t.extra or {}) else _biggest(t.type)
    if isinstance(t, mi.StructType):
        return {f.encode_name: _biggest(f.type) for f in t.fields}
    if isinstance(t, mi.UnionType):
        vals = [_biggest(x) for x in t.types if not isinstance(x, mi.NoneType)]
        return max(vals, key=lambda v: len(msgspec.msgpack.encode(v))) if vals else None
    if isinstance(t, mi.FloatType):
        hi = t.le if t.le is not None else t.lt
        lo = t.ge if t.ge is not None else t.gt
        return float(hi) * 0.999 if hi is not None else float(lo) + 1.5 if lo is not None else 1.5e300
    if isinstance(t, mi.IntType):
        return t.le if t.le is not None else t.lt - 1 if t.lt is not None else 2**62
    if isinstance(t, mi.StrType):
        return "\U0001F4E1" * t.max_length
    if isinstance(t, mi.BytesType):
        return b"\xff" * t.max_length
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return [_biggest(t.item_type)] * t.max_length
    if isinstance(t, mi.LiteralType):
        return max(t.values, key=lambda v: len(str(v)))
    if isinstance(t, mi.EnumType):
        return max((m.value for m in t.cls), key=lambda v: len(str(v)))
    return True if isinstance(t, mi.BoolType) else None


def test_a_message_at_every_limit_fits_its_size_bound():
    """max_payload_bytes is an upper bound: each message built at all its limits (strings of 4-byte characters,
    lists full) encodes within it, envelope at its limits included.  A request is refused beyond it before it
    is unpacked, so a bound too tight would refuse a valid message."""
    import msgspec.inspect as mi

    from shared.protocol.schema import MAX_PAYLOAD_BYTES, MESSAGES, max_payload_bytes

    checked = []
    for name, cls in sorted(MESSAGES.items()):
        bound = max_payload_bytes(cls)
        if bound >= MAX_PAYLOAD_BYTES:
            continue  # weights and checkpoints: bounded by the whole payload's limit alone
        body = _biggest(mi.type_info(cls))
        if name == "mount.goto":
            body.pop("az_deg"), body.pop("el_deg")  # one of the two frames
        try:
            msg = cls.from_body(body)
        except SchemaError:
            continue  # fields that must agree with each other (a reply's tagged data, a tune job's fields)
        data = encode(msg, src="\U0001F4E1" * 128, seq=2**62, t=1.5e300)
        assert len(data) <= bound, (name, len(data), bound)
        assert decode(data)[1] == msg
        checked.append(name)
    assert len(checked) >= 20 and {"command", "mount.goto", "sdr.dwell", "sim.load"} <= set(checked), checked
