"""The Bus on the in-memory transport: routing with Zenoh's wildcards, requests with bounded
waits, liveliness with history, and the subject registry deciding every key's types."""

from __future__ import annotations

import argparse
import threading
import time

import pytest

from conftest import SITE, wait_until
from services.bus import Bus, BusError, Worker
from services.memory import MemoryHub
from services.runtime import ServiceRuntime
from shared.protocol.keys import Keys, intersects
from shared.protocol.messages import AgentStart, Command, DwellRequest, MountGoto, MountState, Reply, ServiceState
from shared.protocol.schema import SchemaError, decode
from shared.protocol.subjects import subject_for

KEYS = Keys(SITE)


@pytest.mark.parametrize("a,b,meet", [
    ("beamlock/s/mount/cmd/goto", "beamlock/s/mount/cmd/goto", True),
    ("beamlock/s/mount/cmd/*", "beamlock/s/mount/cmd/goto", True),
    ("beamlock/s/*/state", "beamlock/s/mount/state", True),
    ("beamlock/**", "beamlock/s/alive/mount/x", True),
    ("beamlock/s/alive/**", "beamlock/s/alive", True),          # ** is zero chunks too
    ("beamlock/s/mount/cmd/*", "beamlock/s/mount/cmd", False),  # * is exactly one
    ("beamlock/s/*/state", "beamlock/s/mount/cmd/goto", False),
    ("beamlock/s/mount/**/goto", "beamlock/*/mount/cmd/goto", True),
    ("beamlock/a/mount/state", "beamlock/b/mount/state", False),
])
def test_key_expressions_intersect_as_in_zenoh(a, b, meet):
    assert intersects(a, b) is meet and intersects(b, a) is meet


@pytest.fixture
def hub():
    return MemoryHub()


def bus(hub, name: str) -> Bus:
    return Bus(hub.transport(), KEYS, "cli", name)


def state(cmd_id: int = 1) -> MountState:
    return MountState(state="IDLE", reason="", commanded_x_deg=0.0, commanded_y_deg=0.0, measured_x_deg=0.0,
                      measured_y_deg=0.0, measured_az_deg=0.0, measured_el_deg=90.0, arrived=True, cmd_id=cmd_id,
                      commander="", hw_t=1.0)


def test_published_telemetry_reaches_each_matching_subscriber_in_order(hub):
    pub, sub = bus(hub, "pub"), bus(hub, "sub")
    worker = Worker("test-sub")
    got, everything = [], []
    sub.subscribe(KEYS.tm("mount", "state"), lambda k, env, m: got.append((env.src, m.cmd_id)), worker)
    sub.transport.subscribe(KEYS.everything(), lambda k, p: everything.append(k))
    for i in range(1, 6):
        pub.publish(KEYS.tm("mount", "state"), state(i))
    wait_until(lambda: len(got) == 5, 5, "five samples")
    assert got == [("cli/pub", i) for i in range(1, 6)]
    assert everything == [KEYS.tm("mount", "state")] * 5
    worker.close()


def test_a_sample_larger_than_its_subject_takes_is_dropped_before_it_is_unpacked(hub, caplog):
    pub, sub = bus(hub, "pub"), bus(hub, "sub")
    worker = Worker("test-big")
    got = []
    sub.subscribe(KEYS.tm("mount", "state"), lambda k, env, m: got.append(m.cmd_id), worker)
    limit = subject_for(KEYS.tm("mount", "state")).max_bytes
    pub.transport.put(KEYS.tm("mount", "state"), b"\x00" * (limit + 1))
    pub.publish(KEYS.tm("mount", "state"), state(7))
    wait_until(lambda: got, 5, "the valid sample")
    assert got == [7] and f"takes at most {limit} bytes" in caplog.text
    worker.close()


def test_the_registry_decides_what_a_key_carries(hub):
    b = bus(hub, "typed")
    with pytest.raises(SchemaError, match="publishes mount.state"):
        b.publish(KEYS.tm("mount", "state"), Command(commander="x"))
    with pytest.raises(ValueError, match="not a telemetry subject"):
        b.publish(KEYS.cmd("mount", "goto"), state())
    with pytest.raises(SchemaError, match="needs a mount.goto"):
        b.request(KEYS.cmd("mount", "goto"), Command(commander="x"), timeout=0.1)


def test_a_queryable_gets_checked_payloads_and_answers_every_request(hub):
    server, client = bus(hub, "server"), bus(hub, "client")
    worker = Worker("test-serve")
    seen = []

    def handler(parts, env, msg):
        seen.append((parts.name, type(msg).__name__))
        if parts.name == "goto":
            return Reply(accepted=True, cmd_id=7)
        if parts.name == "boom":
            raise RuntimeError("bug")
        return Reply(accepted=False, reason=f"unknown verb {parts.name!r}")

    server.serve(KEYS.cmd_all("mount"), handler, worker)
    r = client.request(KEYS.cmd("mount", "goto"), MountGoto(commander="c", x_deg=1.0, y_deg=20.0))
    assert r.accepted and r.cmd_id == 7
    # The bus signed it with its login (by/<login>), which the handler's envelope carries.
    assert client.sign(KEYS.cmd("mount", "goto")) == KEYS.cmd("mount", "goto", client.login)
    # A command on goto is refused by the registry before the handler sees it, and an unsigned one
    # (no by/<login>) before that...
    raw = client.encode(Command(commander="c"))
    answers = [r.payload for r in client.transport.get(KEYS.cmd("mount", "goto", "cli"), raw, 2.0)]
    assert len(answers) == 1 and "needs a mount.goto" in client_decode(answers[0]).reason
    raw = client.encode(MountGoto(commander="c", x_deg=1.0, y_deg=20.0))
    answers = [r.payload for r in client.transport.get(KEYS.cmd("mount", "goto"), raw, 2.0)]
    assert len(answers) == 1 and "names its sender's login" in client_decode(answers[0]).reason
    # ...a verb the registry does not know reaches it, and a bug is still answered.
    assert "unknown verb 'warp'" in client.request(KEYS.cmd("mount", "warp"), Command(commander="c")).reason
    assert "internal error: RuntimeError: bug" in client.request(KEYS.cmd("mount", "boom"), Command(commander="c")).reason
    assert seen == [("goto", "MountGoto"), ("warp", "Command"), ("boom", "Command")]
    worker.close()


def client_decode(payload: bytes):
    return decode(payload)[1]


def test_no_answer_names_the_logins_a_secured_router_lets_ask(hub):
    # A secured router drops a denied query without a word: the caller's error says who may send it.
    viewer = Bus(hub.transport(), KEYS, "cli", "v", login="viewer")
    with pytest.raises(BusError, match=r"'viewer' may not send it \(operator may: docs/SECURITY.md"):
        viewer.request(KEYS.cmd("agent", "start"), AgentStart(scenario={}, policy="fit"), timeout=0.1)
    agent = Bus(hub.transport(), KEYS, "agent", "a")  # login: its service's name, which may command the mount
    with pytest.raises(BusError) as err:
        agent.request(KEYS.cmd("mount", "stop"), Command(commander="c"), timeout=0.1)
    assert "may not" not in str(err.value)
    with pytest.raises(BusError) as err:  # a login no policy names: nothing to add
        bus(hub, "cli").request(KEYS.cmd("mount", "stop"), Command(commander="c"), timeout=0.1)
    assert "router with logins" not in str(err.value)


def test_a_request_nobody_answers_fails_within_its_bound(hub):
    client = bus(hub, "lonely")
    t0 = time.monotonic()
    with pytest.raises(BusError, match="no answer on .*sdr/cmd/dwell after 0.0 s .nothing serves it"):
        client.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=1.0), timeout=0.2)
    assert time.monotonic() - t0 < 0.5
    # A queryable that never answers: the wait is bounded by the timeout, not by the queryable.
    hub.transport().serve(KEYS.cmd("sdr", "dwell", client.login), lambda q: None)
    t0 = time.monotonic()
    with pytest.raises(BusError, match="after 0.[3-9] s .waited the whole 0.3 s"):
        client.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=1.0), timeout=0.3)
    assert 0.3 <= time.monotonic() - t0 < 1.0


def test_a_wildcard_request_gets_one_answer_per_service(hub):
    from beamlock.client import service_states

    running = []
    for name in ("mount", "sdr"):
        rt = ServiceRuntime(name, argparse.Namespace(instance=f"{name}-1", site=SITE), hub.transport())
        rt.announce(lambda n=name: {"who": n})
        running.append(rt)
    states = service_states(hub.transport(), SITE)
    assert [(s.service, s.state["who"]) for s in states] == [("mount", "mount"), ("sdr", "sdr")]
    assert all(isinstance(s, ServiceState) for s in states)
    for rt in running:
        rt.close()


def test_liveliness_tokens_with_history_and_their_going(hub):
    from beamlock.client import live_services

    holder = hub.transport()
    Bus(holder, KEYS, "agent", "a1").declare_token(KEYS.alive("agent", "a1"))
    watcher, worker = bus(hub, "watch"), Worker("test-alive")
    events = []
    watcher.watch_liveliness(KEYS.alive_all(), lambda parts, alive: events.append((parts.service, parts.name, alive)),
                             worker)
    wait_until(lambda: events == [("agent", "a1", True)], 5, "the token already there (history)")
    assert set(live_services(hub.transport(), SITE, wait_s=0.5, need=("agent",))) == {"agent"}
    holder.close()  # the process goes: its token goes with it
    wait_until(lambda: events[-1] == ("agent", "a1", False), 5, "the token's going")
    assert live_services(hub.transport(), SITE, wait_s=0.1) == {}
    worker.close()


def test_callbacks_run_off_the_callers_thread_for_bus_handlers(hub):
    """Bus handlers run on their worker, so a handler may itself make a request (as the mount's
    driver does to the simulator) without blocking the transport."""
    a, b = bus(hub, "a"), bus(hub, "b")
    wa, wb = Worker("a"), Worker("b")
    b.serve(KEYS.state("sim"), lambda *_: ServiceState(service="sim", instance="x", host="h", pid=1, started_t=0.0),
            wb)
    threads = []

    def nested(parts, env, msg):
        threads.append(threading.current_thread().name)
        inner = a.request(KEYS.state("sim"), timeout=2.0)
        return ServiceState(service="mount", instance="y", host="h", pid=2, started_t=0.0, state={"inner": inner.service})

    a.serve(KEYS.state("mount"), nested, wa)
    out = bus(hub, "c").request(KEYS.state("mount"), timeout=2.0)
    assert out.state == {"inner": "sim"} and threads == ["a"]
    wa.close(), wb.close()


def test_a_verb_table_serves_only_declared_verbs_and_names_them_for_an_unknown_one():
    from services.bus import Bus, InlineWorker
    from services.memory import MemoryHub
    from shared.protocol.keys import Keys
    from shared.protocol.messages import Command, Reply

    hub = MemoryHub()
    server, client = (Bus(hub.transport(), Keys("testsite"), svc, "x") for svc in ("sdr", "cli"))
    worker = InlineWorker()
    with pytest.raises(ValueError, match="sdr: verbs the subject registry does not declare: nope"):
        server.serve_verbs("sdr", {"reset": lambda env, msg: Reply(accepted=True), "nope": lambda env, msg: None}, worker)
    server.serve_verbs("sdr", {"reset": lambda env, msg: Reply(accepted=True, reason=f"from {env.src}")}, worker)
    assert client.request(client.keys.cmd("sdr", "reset"), Command(commander=client.src)).reason == f"from {client.src}"
    r = client.request(client.keys.cmd("sdr", "record_stop"), Command(commander=client.src))
    assert not r.accepted and r.reason == "unknown verb 'record_stop'; known: reset"
