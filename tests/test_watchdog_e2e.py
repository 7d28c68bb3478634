"""The watchdog with real processes over a real router: the dish stops when the agent process is
killed (its liveliness token goes within milliseconds) or hangs (its lease lapses)."""

from __future__ import annotations

import signal
import time

import pytest

from conftest import SITE, Collector, scenario_file, wait_until
from services.bus import Bus
from shared.protocol.keys import Keys
from shared.scenario import load_scenario
from shared.protocol.schema import decode

pytestmark = pytest.mark.e2e
KEYS = Keys(SITE)


def raw_query(session, key: str, payload: bytes | None):
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert replies, f"no reply on {key}"
    _, msg = decode(replies[0].ok.payload.to_bytes())
    return msg


def sim_moves(session) -> int:
    return raw_query(session, KEYS.state("sim"), None).state["moves"]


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
    from services.control import start_track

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
