"""The mount over a real router, with the simulator as its hardware: bad commands change
nothing, and the watchdog stops the dish when the agent is killed."""

from __future__ import annotations

import signal
import time

import msgpack
import pytest

from conftest import SITE, Collector, scenario_file, wait_until
from services.bus import Bus
from shared.keys import Keys
from shared.messages import Command, MountGoto, Reply, ServiceState
from shared.scenario import load_scenario
from shared.schema import decode

KEYS = Keys(SITE)


def raw_query(session, key: str, payload: bytes | None):
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert replies, f"no reply on {key}"
    _, msg = decode(replies[0].ok.payload.to_bytes())
    return msg


def sim_moves(session) -> int:
    st = raw_query(session, KEYS.state("sim"), None)
    assert isinstance(st, ServiceState)
    return st.state["moves"]


@pytest.fixture(scope="module")
def mount_stack(module_bench):
    module_bench.router()
    module_bench.service("sim")
    module_bench.service("mount")
    return module_bench


def envelope(body: dict, mtype: str = "mount.goto") -> bytes:
    return msgpack.packb({"v": 1, "type": mtype, "t": 0.0, "src": "cli/test", "seq": 1, "body": body})


BAD = [
    ("goto", envelope({"commander": "t", "x_deg": float("nan"), "y_deg": 10.0}), "finite"),
    ("goto", envelope({"commander": "t", "x_deg": float("inf"), "y_deg": 10.0}), "finite"),
    ("goto", envelope({"commander": "t", "x_deg": "ten", "y_deg": 10.0}), "x_deg"),
    ("goto", envelope({"commander": "t", "x_deg": 10.0, "y_deg": 10.0, "turbo": True}), "turbo"),
    ("goto", envelope({"commander": "t", "x_deg": 89.0, "y_deg": 0.0}), "soft limits"),
    ("goto", envelope({"commander": "t", "az_deg": 90.0, "el_deg": 9.0}), "below the limit"),
    ("goto", b"\xc1 not msgpack", "msgpack"),
    ("goto", None, "payload is required"),
    ("warp", envelope({"commander": "t"}, "command"), "unknown verb"),
    ("goto", msgpack.packb({"v": 99, "type": "mount.goto", "t": 0.0, "src": "x", "seq": 1, "body": {}}), "version"),
]


@pytest.mark.parametrize("verb,payload,reason", BAD, ids=[b[2] for b in BAD])
def test_rejected_commands_do_not_move_the_dish(mount_stack, verb, payload, reason):
    s = mount_stack.client()
    moves = sim_moves(s)
    reply = raw_query(s, KEYS.cmd("mount", verb), payload)
    assert isinstance(reply, Reply) and not reply.accepted
    assert reason in reply.reason
    st = raw_query(s, KEYS.state("mount"), None).state
    assert st["state"] in ("IDLE", "STOWED") and not st["tracking"]
    assert sim_moves(s) == moves


def test_a_valid_goto_moves_and_arrives(mount_stack):
    s = mount_stack.client()
    bus = Bus(s, KEYS, "cli", "goto-test")
    states = Collector(s, KEYS.tm("mount", "state"))
    moves = sim_moves(s)
    r = bus.request(KEYS.cmd("mount", "goto"), MountGoto(commander=bus.src, x_deg=5.0, y_deg=10.0, track=False))
    assert r.accepted
    st = states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived, what="arrival")
    assert st.measured_x_deg == pytest.approx(5.0, abs=0.05) and st.measured_y_deg == pytest.approx(10.0, abs=0.05)
    assert sim_moves(s) == moves + 1
    assert bus.request(KEYS.cmd("mount", "stow"), Command(commander=bus.src)).accepted
    states.wait_for(lambda m: m.state == "STOWED", what="stowed")
    states.close()
    bus.close()


@pytest.fixture
def tracking_stack(bench, tmp_path):
    bench.router()
    # Paced at 500x real time: the slew from stow takes ~1 s of wall time, then the session is mid-track.
    bench.service("sim", "--speed", "500")
    bench.service("mount")
    bench.service("sdr")
    bench.service("ephemeris")
    agent = bench.service("agent")
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T03:00:00+07:00"})
    return bench, agent, load_scenario(path)


def start_session(bench, scenario):
    from services.client import start_track

    s = bench.client()
    bus = Bus(s, KEYS, "cli", "watchdog-test")
    states = Collector(s, KEYS.tm("mount", "state"))
    start_track(bus, scenario, "fit", 1, "watchdog-test")
    states.wait_for(lambda m: m.state == "TRACKING", timeout=30, what="a tracking mount")
    return s, states


@pytest.mark.parametrize("sig,within_s", [(signal.SIGKILL, 1.5), (signal.SIGSTOP, 8.0)], ids=["kill", "hang"])
def test_watchdog_stops_the_dish_when_the_agent_dies(tracking_stack, sig, within_s):
    bench, agent, scenario = tracking_stack
    s, states = start_session(bench, scenario)
    killed = time.monotonic()
    agent.popen.send_signal(sig)
    halt = states.wait_for(lambda m: "watchdog" in m.reason, timeout=within_s, what="the watchdog's stop")
    assert halt.state == "IDLE"
    assert time.monotonic() - killed < within_s
    # Nothing moves afterwards: no new motion reaches the simulator over the next second.
    wait_until(lambda: raw_query(s, KEYS.state("mount"), None).state["state"] == "IDLE", 5, "mount idle")
    moves = sim_moves(s)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        assert sim_moves(s) == moves
    if sig == signal.SIGSTOP:
        agent.popen.send_signal(signal.SIGCONT)
    states.close()
