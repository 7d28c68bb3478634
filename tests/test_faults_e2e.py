"""Faults with real processes: the launcher's stack (router and services as processes, restarted
when they die, as `beamlock up` runs them), a session followed by the CLI's client, and SIGKILL of
one service mid-session, then of the router.  Each session completes with the lost steps counted,
or ends in ERROR or a clear client error within 60 s; none hangs, and no recorded step is lost."""

from __future__ import annotations

import os
import signal
import time

import pytest

from agent_svc.recorder import read_session
from beamlock.client import connect, live_services, run_track
from conftest import SITE, Collector, in_thread, scenario_file
from services.control import ClientError
from services.launcher import TRACKING, Supervisor, free_port
from shared.protocol.keys import Keys
from shared.scenario import load_scenario

pytestmark = pytest.mark.e2e
KEYS = Keys(SITE)
BOUND_S = 60.0


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    path = scenario_file(tmp, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:40:00+07:00"})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sup = Supervisor(endpoint=endpoint, site=SITE, config=str(path), service_args={"sim": ["--scenario", str(path)]},
                     log_dir=tmp / "logs", services=TRACKING)
    sup.start()
    events: list[str] = []
    sup.watch(events.append, period_s=0.2)
    session = connect(endpoint)
    assert set(live_services(session, SITE, wait_s=40, need=TRACKING)) >= set(TRACKING), "the stack did not come up"
    yield sup, session, load_scenario(path), events
    session.close()
    sup.stop()


def follow_with_a_kill(stack, victim: str, silence_s: float = 15.0):
    sup, session, scenario, events = stack
    live_services(session, SITE, wait_s=40, need=TRACKING)  # whatever the last case killed is back
    steps = Collector(session, KEYS.tm("agent", "step"))
    t, out = in_thread(lambda: run_track(session, scenario, "fit", 3, show_status=False, silence_s=silence_s))
    steps.wait_for(lambda m: m.step >= 5, timeout=60, what="five steps")
    killed = time.monotonic()
    os.kill(sup.pids()[victim], signal.SIGKILL)
    t.join(BOUND_S + 30)
    assert not t.is_alive(), f"the session hung after {victim} was killed"
    steps.close()
    return out, time.monotonic() - killed, events


@pytest.mark.parametrize("victim", ["sdr", "ephemeris", "mount", "router"])
def test_a_killed_service_or_router_is_restarted_and_the_session_completes(stack, victim):
    out, took, events = follow_with_a_kill(stack, victim)
    assert "error" not in out, f"{out.get('error')}; launcher: {events}"
    s = out["result"]
    assert s["phase"] == "DONE", s["message"]
    assert any(f"{victim} exited" in e for e in events), events
    assert s["steps_lost"] >= 1 or victim == "router", s  # a router blip may fall between two requests
    _, recorded, summary = read_session(s["record"])
    assert len(recorded) == s["steps"] and [r["step"] for r in recorded] == list(range(len(recorded)))
    print(f"\n{victim}: killed; session DONE {took:.1f} s later; steps lost {s['steps_lost']}; "
          f"outages {s['outages']}; recorded {len(recorded)} of {s['steps']}")


def test_a_killed_agent_is_reported_by_the_client_within_the_bound(stack):
    out, took, events = follow_with_a_kill(stack, "agent")
    assert isinstance(out.get("error"), ClientError), out
    assert "has not answered for" in str(out["error"]) and took < BOUND_S
    print(f"\nagent: killed; the client gave up {took:.1f} s later: {out['error']}")
