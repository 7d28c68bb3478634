"""Sessions have an owner: a second client is refused and changes nothing, a preempting one ends
the first cleanly, and a session's outcome is taken only from the agent that runs it (a forged
status, an impostor's state answers, a second agent answering the start).  All on the in-memory
bus, with the real services."""

from __future__ import annotations

import threading

import pytest

from beamlock.client import run_track
from conftest import SITE, Collector, in_thread, scenario_file
from services.bus import Bus, Worker
from services.control import ClientError, start_track
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentStatus, Reply, ServiceState, SessionStarted
from shared.scenario import load_scenario

KEYS = Keys(SITE)
FIGURES = ("mae_deg", "max_deg", "rms_deg", "steps", "sim_s", "phase")


@pytest.fixture
def stack(memory, tmp_path):
    memory.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name)
    return memory


@pytest.fixture
def scenario(tmp_path):
    return load_scenario(scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00",
                                                           "end": "2025-08-21T23:30:00+07:00"}))


def alone(stack, scenario) -> dict:
    return run_track(stack.transport(), scenario, "fit", 3, show_status=False)


@pytest.mark.slow
def test_a_second_client_is_refused_and_the_first_session_is_unchanged(stack, scenario, tmp_path):
    reference = alone(stack, scenario)
    steps = Collector(stack.transport(), KEYS.tm("agent", "step"))
    first, out = in_thread(lambda: run_track(stack.transport(), scenario, "fit", 3, show_status=False))
    steps.wait_for(lambda m: m.step >= 3, timeout=30, what="the first session's steps")
    other = load_scenario(scenario_file(tmp_path, scenario={"start": "2025-08-21T20:00:00+07:00",
                                                            "end": "2025-08-21T21:00:00+07:00"}))
    second = stack.bus("second-client")
    for policy in ("fit", "bogus"):
        with pytest.raises(ClientError, match="is running; stop it first"):
            start_track(second, other, policy, 9, f"second-{policy}")
    first.join(60)
    assert "error" not in out, out.get("error")
    got = out["result"]
    assert got["phase"] == "DONE"
    for k in FIGURES:
        assert got[k] == pytest.approx(reference[k], abs=1e-9) if isinstance(got[k], float) else got[k] == reference[k], k
    steps.close()


def test_a_preempting_start_ends_the_first_session_then_runs(stack, scenario):
    steps = Collector(stack.transport(), KEYS.tm("agent", "step"))
    first, out = in_thread(lambda: run_track(stack.transport(), scenario, "fit", 3, show_status=False))
    steps.wait_for(lambda m: m.step >= 3, timeout=30, what="the first session's steps")
    bus = stack.bus("preempting")
    start_track(bus, scenario, "program", 4, "preempting", preempt=True)
    first.join(60)
    assert "error" not in out, out.get("error")
    assert out["result"]["phase"] == "STOPPED" and "stopped by command" in out["result"]["message"]
    steps.wait_for(lambda m: m.session_id == "preempting", timeout=30, what="the new session's steps")
    steps.close()


@pytest.mark.slow
def test_a_forged_status_and_an_impostors_state_cannot_end_a_session(stack, scenario):
    reference = alone(stack, scenario)
    forger = Bus(stack.transport(), KEYS, "agent", "forger")
    fake_summary = {"phase": "DONE", "mae_deg": 0.0, "max_deg": 0.0, "steps": 999}
    stop = threading.Event()
    seen: set[str] = set()

    def forge():
        while not stop.wait(0.01):
            for sid in list(seen):
                forger.publish(KEYS.tm("agent", "status"),
                               AgentStatus(session_id=sid, phase="DONE", policy="fit", t=0.0, step=999, error_deg=0.0,
                                           snr_db=30.0, summary=fake_summary))

    # The impostor also answers agent/state with the session ended.
    worker = Worker("impostor")

    def fake_state(parts, env, msg):
        sid = next(iter(seen), "")
        return ServiceState(service="agent", instance="forger", host="h", pid=1, started_t=0.0,
                            state={"session_id": sid, "phase": "DONE", "summary": fake_summary})

    forger.serve(KEYS.state("agent"), fake_state, worker)
    steps = Collector(stack.transport(), KEYS.tm("agent", "step"))
    threading.Thread(target=lambda: [seen.add(steps.wait_for(lambda m: True, timeout=30).session_id)],
                     daemon=True).start()
    threading.Thread(target=forge, daemon=True).start()
    try:
        got = run_track(stack.transport(), scenario, "fit", 3, show_status=False)
    finally:
        stop.set()
    assert seen, "the forger never learnt the session id: the test proved nothing"
    assert got["phase"] == "DONE" and got["steps"] == reference["steps"] != 999
    assert got["mae_deg"] == pytest.approx(reference["mae_deg"], abs=1e-9)
    steps.close()
    worker.close()


def test_two_services_answering_the_start_are_both_distrusted(stack, scenario):
    impostor, worker = Bus(stack.transport(), KEYS, "agent", "impostor"), Worker("impostor-start")
    impostor.serve(KEYS.cmd_all("agent"), lambda *_: Reply(accepted=True, data=SessionStarted(session_id="x", record="x.jsonl")),
                  worker)
    with pytest.raises(ClientError, match="2 services answer as the agent"):
        start_track(stack.bus("careful"), scenario, "fit", 1, "careful")
    worker.close()


def test_a_session_whose_world_is_reloaded_ends_in_error(stack, scenario):
    from shared.protocol.messages import SimLoad

    steps = Collector(stack.transport(), KEYS.tm("agent", "step"))
    run, out = in_thread(lambda: run_track(stack.transport(), scenario, "fit", 3, show_status=False))
    steps.wait_for(lambda m: m.step >= 3, timeout=30, what="steps")
    meddler = stack.bus("meddler")
    assert meddler.request(KEYS.cmd("sim", "load"), SimLoad(scenario=scenario.to_dict(), seed=5)).accepted
    run.join(60)
    assert out["result"]["phase"] == "ERROR" and "clock went back" in out["result"]["message"]
    steps.close()


@pytest.mark.parametrize("field,value", [("session_id", "../escape"), ("session_id", ".hidden"),
                                         ("record_path", "/tmp/elsewhere.jsonl"), ("record_path", "a/b.jsonl")])
def test_a_session_id_or_record_path_that_is_not_a_plain_file_name_is_refused(stack, scenario, tmp_path, field, value):
    from shared.protocol.messages import AgentStart

    bus = stack.bus("path-test")
    body = {"scenario": scenario.to_dict(), "policy": "fit", "session_id": "ok", field: value}
    reply = bus.request(KEYS.cmd("agent", "start"), AgentStart(**body))
    assert isinstance(reply, Reply) and not reply.accepted and f"{field} " in reply.reason and "file name" in reply.reason
    assert stack.running["agent"].core.state()["phase"] == "IDLE"
