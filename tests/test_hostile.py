"""Hostile input (issue 24): what one well-formed message from someone who may publish or query on
the bus could do, and no longer does.

Bounded inputs: a time far out is refused with its bound in the reason, and a refused query changes
nothing.  Before, one `PositionQuery(times=[1e308])` stored an empty interpolation grid in the
ephemeris service's track, and every later query of that target failed with an IndexError until the
service restarted (a `TruthQuery(t=1e308)` did the same to the simulator).  Telemetry is a hint,
not a report: a forged `mount.state` or `agent.status` is not believed."""

from __future__ import annotations

import threading
import time

import msgpack
import pytest

from conftest import SITE, scenario_file
from ephemeris_svc.service import Ephemeris
from shared.config import SiteConfig
from shared.physics.targets import TargetSpecError, make_track
from shared.protocol.keys import Keys
from shared.protocol.messages import PositionQuery, Reply
from shared.protocol.schema import SCHEMA_VERSION, SchemaError, decode

T0 = 1755792000.0  # 2025-08-21 16:00 UTC
M33 = {"kind": "catalog", "name": "M33"}
YEAR = 365.25 * 86400.0


def _envelope(mtype: str, body: dict) -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, "type": mtype, "t": 0.0, "src": "cli/attacker", "seq": 1, "body": body})


def test_a_track_refuses_times_its_grid_cannot_hold_and_keeps_answering():
    tr = make_track(M33, SiteConfig())
    before = tr.azel([T0])
    grid = tr._times.copy()
    for bad in ([1e308], [1e18], [-1e18]):
        with pytest.raises(TargetSpecError, match="beyond what its 30 s grid can hold"):
            tr.azel(bad)
        assert (tr._times == grid).all()  # nothing stored
    assert tr.azel([T0]) == before


@pytest.mark.parametrize("times", [[1e308], [1e12], [-3e9], [T0, 1e308]])
def test_query_times_beyond_1900_2200_are_a_schema_error_naming_the_field(times):
    with pytest.raises(SchemaError, match="times"):
        decode(_envelope("ephemeris.position_query", {"target": M33, "times": times}))
    with pytest.raises(SchemaError, match="'t'"):
        decode(_envelope("sim.truth_query", {"t": times[-1]}))


def test_the_ephemeris_refuses_times_years_from_its_clock_and_keeps_nothing_for_them():
    eph = Ephemeris(SiteConfig(), clock=lambda: T0)
    for t in (T0 - 10.5 * YEAR, T0 + 10.5 * YEAR):
        with pytest.raises(TargetSpecError, match=r"more than 10 years from this service's clock \(2025-08-21 16:00 UTC\)"):
            eph.position(PositionQuery(target=M33, times=[T0, t]))
    assert eph._cache == {} and eph.queries == 0  # a refused query keeps no track
    # A query its track cannot answer (a span too long) keeps none either; then one that it can.
    with pytest.raises(TargetSpecError, match="at most 7 days in one request"):
        eph.position(PositionQuery(target=M33, times=[T0, T0 + 8 * 86400.0]))
    assert eph._cache == {}
    ok = eph.position(PositionQuery(target=M33, times=[T0 + 9 * YEAR]))
    assert len(eph._cache) == 1 and ok.el_deg


def test_the_sims_truth_refuses_times_years_from_its_clock():
    from shared.paths import SCENARIOS
    from shared.scenario import load_scenario
    from sim_svc.world import World

    world = World(load_scenario(SCENARIOS / "paper-m33.toml"), speed=0.0)
    good = world.truth(world.t)
    with pytest.raises(TargetSpecError, match="more than 10 years from the sim's clock"):
        world.truth(world.t + 11 * YEAR)
    assert world.truth(world.t) == good


def test_hostile_queries_leave_a_running_session_done_and_the_next_one_normal(memory, tmp_path):
    from services.control import follow_session, start_track
    from shared.scenario import load_scenario

    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:40:00+07:00"})
    memory.service("sim", "--scenario", str(path), "--config", str(path))
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name, "--config", str(path), *(["--sessions", str(tmp_path)] if name == "agent" else []))
    scenario = load_scenario(path)
    bus, keys = memory.bus("bounds-test"), Keys(SITE)
    attacker = memory.transport()

    def attack():
        for body in ({"target": scenario.ephemeris_target, "times": [1e308]},
                     {"target": scenario.ephemeris_target, "times": [time.time() + 11 * YEAR]},  # the service's clock
                     {"target": scenario.ephemeris_target, "times": [scenario.t_start, scenario.t_start + 30 * 86400.0]}):
            for reply in attacker.get(keys.query("ephemeris", "position"), _envelope("ephemeris.position_query", body), 5.0):
                _, msg = decode(reply.payload)
                assert isinstance(msg, Reply) and not msg.accepted, msg  # refused, each with why
        for reply in attacker.get(keys.query("sim", "truth"), _envelope("sim.truth_query", {"t": 1e308}), 5.0):
            _, msg = decode(reply.payload)
            assert isinstance(msg, Reply) and not msg.accepted

    summaries = []
    for session in ("bounds-1", "bounds-2"):
        agent_id = start_track(bus, scenario, "fit", 1, session)
        if session == "bounds-1":
            attack()  # while the first session runs
        summaries.append(follow_session(bus, agent_id, session, threading.Event(), timeout_s=120))
    for s in summaries:
        assert s["phase"] == "DONE" and s["summary"]["steps"] > 50 and s["summary"]["steps_lost"] == 0, s
    first, second = (s["summary"] for s in summaries)
    assert first["steps"] == second["steps"] and first["mae_deg"] == second["mae_deg"]  # before and after, alike
    bus.close()


def _session_stack(memory, tmp_path):
    """The five services a session needs on the memory bus, the sim unpaced x1000; the 40-minute scenario."""
    from shared.scenario import load_scenario

    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:40:00+07:00"})
    memory.service("sim", "--speed", "1000", "--scenario", str(path), "--config", str(path))
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name, "--config", str(path), *(["--sessions", str(tmp_path)] if name == "agent" else []))
    return load_scenario(path)


def test_a_forged_mount_report_leaves_the_session_done_and_is_counted(memory, tmp_path):
    # One mount.state published by someone else, IDLE with a huge cmd_id (src mount/forged): before,
    # the agent kept the highest cmd_id seen, dropped every genuine report after it, and the session
    # ended at once, "mount stopped: IDLE (forged)".  Now telemetry only wakes the wait, which asks
    # the state of the mount that answered its commands.
    from services.control import follow_session, start_track
    from shared.protocol.messages import MountState
    from shared.protocol.schema import encode
    from shared.protocol.subjects import TELEMETRY

    scenario = _session_stack(memory, tmp_path)
    bus, keys = memory.bus("forge-test"), Keys(SITE)
    forger = memory.transport()
    forged = MountState(state="IDLE", reason="forged", commanded_x_deg=0.0, commanded_y_deg=0.0, measured_x_deg=0.0,
                        measured_y_deg=0.0, measured_az_deg=0.0, measured_el_deg=90.0, arrived=False,
                        cmd_id=2 ** 62, commander="", hw_t=0.0)
    from conftest import Collector

    steps = Collector(bus.transport, keys.tm("agent", "step"))
    agent_id = start_track(bus, scenario, "fit", 1, "forged-1")
    steps.wait_for(lambda m: m.step >= 3, timeout=60, what="the session under way")
    for _ in range(5):
        forger.put(keys.tm("mount", "state"), encode(forged, src="mount/forged", seq=1, t=time.time()), TELEMETRY)
    done = follow_session(bus, agent_id, "forged-1", threading.Event(), timeout_s=120)
    assert done["phase"] == "DONE", done
    summary = done["summary"]
    assert summary["steps_lost"] == 0 and summary["ignored_reports"] >= 1, summary
    again = follow_session(bus, start_track(bus, scenario, "fit", 1, "forged-2"), "forged-2", threading.Event(), 120)
    assert again["phase"] == "DONE" and again["summary"]["steps"] == summary["steps"], again
    steps.close()
    bus.close()


def test_a_forged_agent_status_is_not_shown_on_the_live_line(memory, tmp_path, capsys, monkeypatch):
    # Before, run_track printed every agent.status with the session's id (`up`'s and `track`'s live
    # line), whoever published it.  Now the line shows what the agent that runs the session says.
    from beamlock.client import run_track
    from shared.protocol.messages import AgentStatus
    from shared.protocol.schema import encode
    from shared.protocol.subjects import TELEMETRY
    from shared.scenario import load_scenario
    from conftest import Collector

    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:20:00+07:00"})
    memory.service("sim", "--speed", "600", "--scenario", str(path), "--config", str(path))
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name, "--config", str(path), *(["--sessions", str(tmp_path)] if name == "agent" else []))
    keys, forger = Keys(SITE), memory.transport()
    statuses = Collector(memory.transport(), keys.tm("agent", "status"))
    forged_sent = threading.Event()

    def forge():
        st = statuses.wait_for(lambda m: m.phase in ("ACQUIRE", "TRACK"), timeout=60, what="the session under way")
        fake = AgentStatus(session_id=st.session_id, phase="TRACK", policy="fit", t=st.t, step=98765,
                           error_deg=42.0, snr_db=-99.0)
        for _ in range(20):
            forger.put(keys.tm("agent", "status"), encode(fake, src="agent/forged", seq=1, t=time.time()), TELEMETRY)
            time.sleep(0.05)
        forged_sent.set()

    import sys

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # a terminal: the line is redrawn for every status
    t = threading.Thread(target=forge, daemon=True)
    t.start()
    final = run_track(memory.transport(), load_scenario(path), "fit", 1, show_status=True, timeout_s=120)
    t.join(10)
    assert forged_sent.is_set() and final["phase"] == "DONE", final
    err = capsys.readouterr().err
    assert "step" in err and "98765" not in err and "42.0000" not in err, err
    statuses.close()


def test_a_session_stopped_by_someone_else_ends_saying_who(memory, tmp_path):
    """A stop from another commander (a person's rotctl S through beamlock rotctld) mid-session: before, the
    session's next goto took the dish back and it ran on to DONE as if nothing had happened; now it ends
    STOPPED, and its message names who stopped it."""
    from services.control import follow_session, start_track
    from shared.protocol.messages import Command

    scenario = _session_stack(memory, tmp_path)
    bus, keys = memory.bus("stop-test"), Keys(SITE)
    from conftest import Collector

    steps = Collector(bus.transport, keys.tm("agent", "step"))
    agent_id = start_track(bus, scenario, "fit", 1, "stopped-1")
    steps.wait_for(lambda m: m.step >= 3, timeout=60, what="the session under way")
    person = memory.bus("gpredict")
    assert person.request(keys.cmd("mount", "stop"), Command(commander=person.src, reason="rotctld client")).accepted
    done = follow_session(bus, agent_id, "stopped-1", threading.Event(), timeout_s=120)
    assert done["phase"] == "STOPPED" and f"stopped by {person.src}" in done["message"], done
    # The next session starts with its own stop, and runs.
    again = follow_session(bus, start_track(bus, scenario, "fit", 1, "stopped-2"), "stopped-2", threading.Event(), 120)
    assert again["phase"] == "DONE", again
    steps.close()
    bus.close()
