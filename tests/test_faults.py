"""Sessions that survive: a service that goes away mid-session (its link closed, as a killed
process's is) and comes back is waited for, the step in progress is redone and counted lost, and
nothing is recorded twice or lost; one that stays away ends the session in ERROR within the
budget; a lost agent is reported by the client within a bound.  On the in-memory bus with the
real services; test_faults_e2e.py does it with SIGKILL and the launcher's restarts."""

from __future__ import annotations

import time

import pytest

from agent_svc.recorder import read_session
from beamlock.client import run_track
from conftest import SITE, Collector, in_thread, scenario_file
from services.control import ClientError
from shared.protocol.keys import Keys
from shared.scenario import load_scenario

KEYS = Keys(SITE)


@pytest.fixture
def scenario(tmp_path):
    return load_scenario(scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00",
                                                           "end": "2025-08-21T23:30:00+07:00"}))


def start_stack(memory, *agent_args: str):
    memory.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris"):
        memory.service(name)
    memory.service("agent", *agent_args)


def kill(memory, name: str) -> None:
    """As SIGKILL looks from the bus: the link goes (token and queryables with it), then the rest."""
    memory.running[name].runtime.transport.close()
    memory.stop(name)


def session_in_thread(memory, scenario, **kw):
    return in_thread(lambda: run_track(memory.transport(), scenario, "fit", 3, show_status=False, **kw))


@pytest.mark.parametrize("service", ["sdr", "ephemeris", "mount"])
@pytest.mark.slow
def test_a_service_that_dies_and_comes_back_costs_a_step_not_the_session(memory, scenario, service):
    start_stack(memory)
    alone = run_track(memory.transport(), scenario, "fit", 3, show_status=False)
    steps = Collector(memory.transport(), KEYS.tm("agent", "step"))
    t, out = session_in_thread(memory, scenario)
    steps.wait_for(lambda m: m.session_id != alone["session_id"] and m.step >= 5, timeout=30, what="five steps")
    kill(memory, service)
    time.sleep(0.3)  # away for a while: the agent's requests fail meanwhile
    memory.service(service)
    t.join(60)
    assert "error" not in out, out.get("error")
    s = out["result"]
    assert s["phase"] == "DONE", s["message"]
    assert s["steps_lost"] >= 1 and s["outages"] and s["outages"][0]["what"].startswith(service)
    assert 0.2 < s["outages"][0]["wall_s"] < 10
    # Every step is recorded once, numbered without a gap, and the session still tracks.
    _, recorded, summary = read_session(s["record"])
    assert [r["step"] for r in recorded] == list(range(len(recorded))) and summary["steps_lost"] == s["steps_lost"]
    assert s["mae_deg"] < 3 * alone["mae_deg"] + 0.01
    steps.close()


@pytest.mark.slow
def test_a_service_that_stays_away_ends_the_session_in_error_within_the_budget(memory, scenario):
    start_stack(memory, "--outage-budget", "1.0")
    steps = Collector(memory.transport(), KEYS.tm("agent", "step"))
    t, out = session_in_thread(memory, scenario)
    steps.wait_for(lambda m: m.step >= 3, timeout=30, what="three steps")
    t0 = time.monotonic()
    kill(memory, "sdr")
    t.join(30)
    s = out["result"]
    assert s["phase"] == "ERROR" and "sdr dwell: no answer for" in s["message"] and "1 s budget" in s["message"]
    assert out["ended_at"] - t0 < 5
    steps.close()


def test_a_lost_agent_is_reported_by_the_client_within_its_bound(memory, scenario):
    start_stack(memory)
    steps = Collector(memory.transport(), KEYS.tm("agent", "step"))
    t, out = session_in_thread(memory, scenario, silence_s=1.0)
    steps.wait_for(lambda m: m.step >= 3, timeout=30, what="three steps")
    t0 = time.monotonic()
    kill(memory, "agent")  # its core's close may take seconds (its session thread parks): not the client's
    t.join(30)
    assert isinstance(out.get("error"), ClientError)
    assert "has not answered for" in str(out["error"]) and "outcome is unknown" in str(out["error"])
    assert out["ended_at"] - t0 < 5
    steps.close()


def test_a_stop_during_a_long_slew_ends_the_session_at_once_and_halts_the_dish(memory, scenario):
    """The acquiring slew takes minutes at the sim's real-time pace: a stop must not wait it out
    (the agent once waited for the arrival before it looked at the stop)."""
    from shared.protocol.messages import Command

    memory.service("sim", "--speed", "1")
    for name in ("mount", "sdr", "ephemeris"):
        memory.service(name)
    memory.service("agent")
    mount = Collector(memory.transport(), KEYS.tm("mount", "state"))
    t, out = session_in_thread(memory, scenario)
    slewing = mount.wait_for(lambda m: m.state == "SLEWING", timeout=30, what="the acquiring slew")
    bus = memory.bus()
    t0 = time.monotonic()
    reply = bus.request(KEYS.cmd("agent", "stop"), Command(commander=bus.src, reason="test"), timeout=5.0)
    assert reply.accepted, reply
    t.join(30)
    assert "error" not in out, out.get("error")
    assert out["result"]["phase"] == "STOPPED", out["result"]
    assert out["ended_at"] - t0 < 4
    # The dish was halted on its way: it stands short of where it was going.
    halted = mount.wait_for(lambda m: m.cmd_id > slewing.cmd_id and m.state == "IDLE", timeout=10,
                            what="the mount to stop")
    assert not halted.arrived
    assert abs(halted.measured_x_deg - slewing.commanded_x_deg) + abs(halted.measured_y_deg - slewing.commanded_y_deg) > 1
    mount.close()


def test_a_halt_whose_report_was_lost_after_the_slew_began_ends_the_wait(memory):
    """The agent saw its move start (SLEWING) and then lost the link; the mount's watchdog halted
    with a newer command id, and only a state poll tells the agent.  The wait must end there (it
    once waited on the SLEWING report for ever: tests/test_netns_e2e.py under load)."""
    from agent_svc.telescope import BusTelescope, _Outage
    from shared.protocol.messages import MountState

    def state(name, cmd_id, reason):
        return MountState(state=name, reason=reason, commanded_x_deg=0.0, commanded_y_deg=0.0, measured_x_deg=0.0,
                          measured_y_deg=0.0, measured_az_deg=0.0, measured_el_deg=90.0, arrived=False,
                          cmd_id=cmd_id, commander="", hw_t=0.0)

    tel = BusTelescope(memory.bus("agent"), {"kind": "fixed", "x_deg": 0.0, "y_deg": 0.0}, {})
    try:
        tel._on_state(None, None, state("SLEWING", 41, "goto"))
        tel._poll_mount = lambda: state("IDLE", 42, "watchdog: commander agent/x silent for more than 3 s")
        t0 = time.monotonic()
        with pytest.raises(_Outage, match="halted on its watchdog"):
            tel._wait_arrival(41, tel._mount_left, 0)
        assert time.monotonic() - t0 < 5.0
    finally:
        tel.close()
