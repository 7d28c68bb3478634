"""The tracking session in one process (LocalTelescope: the mount core on a simulated World),
and the agent service's command validation on the (in-memory) bus."""

from __future__ import annotations

import pytest

from conftest import SITE, scenario_file
from agent_svc.policies import UnknownPolicyError, make_policy, policy_for
from agent_svc.session import TrackingSession
from shared.physics import coords
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentStart, Command, Reply
from shared.scenario import load_scenario
from shared.physics.targets import make_track
from beamlock.inprocess import LocalTelescope, run_inprocess
from sim_svc.world import World


def run(path, policy="fit", seed=None):
    sc = load_scenario(path, seed)
    world = World(sc, speed=0.0)
    session = TrackingSession(sc, policy_for(policy, sc), LocalTelescope(world, sc))
    return sc, session.run()


@pytest.mark.slow
def test_parks_until_the_target_clears_the_elevation_limit_then_tracks(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T20:00:00+07:00", "end": "2025-08-21T22:45:00+07:00"})
    sc, result = run(path)
    assert result.phase == "DONE" and result.steps
    # M33 rises at ~21:18 UTC+7; the scan circle (radius 1 deg) clears the 10 deg mask about an hour later.
    assert result.rise_t > sc.t_start + 3600
    track = make_track(sc.target, sc.config.site)
    _, el = track.azel([result.rise_t])
    assert el[0] >= sc.config.site.elevation_limit_deg + sc.agent.scan_radius_deg
    assert all(s.t >= result.rise_t for s in result.steps)
    assert all(s.scored for s in result.steps)
    assert [s.phase for s in result.steps[:4]] == ["ACQUIRE", "ACQUIRE", "ACQUIRE", "TRACK"]
    errors = [s.error_deg for s in result.steps]
    assert max(errors) < 0.06 and sum(errors) / len(errors) < 0.015


@pytest.mark.slow
def test_acquires_from_an_offset_start(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:40:00+07:00"},
                         agent={"start_offset_x_deg": 0.4, "start_offset_y_deg": -0.3})
    _, result = run(path)
    first, late = result.steps[0], result.steps[-30:]
    # It really started off the source: the first scan circle was centred ~0.45 deg away.
    cx, cy = sum(first.scan_x_deg) / 3, sum(first.scan_y_deg) / 3
    assert coords.separation_deg(cx, cy, first.true_x_deg, first.true_y_deg) > 0.3
    assert max(s.error_deg for s in late) < 0.04


@pytest.mark.slow
def test_a_random_walk_is_tracked_without_an_ephemeris(tmp_path):
    path = scenario_file(tmp_path, base="random-walk.toml",
                         scenario={"start": "2025-08-21T20:00:00+07:00", "end": "2025-08-21T21:30:00+07:00"})
    sc, result = run(path)
    assert sc.agent.knowledge == "start"
    errors = [s.error_deg for s in result.steps]
    assert sum(errors) / len(errors) < 0.05
    # The target really moved: far more than the tracking error.
    first, last = result.steps[0], result.steps[-1]
    assert coords.separation_deg(first.true_x_deg, first.true_y_deg, last.true_x_deg, last.true_y_deg) > 0.5


def test_program_follows_the_ephemeris_and_inherits_the_pointing_model_error(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"},
                         sim={"pointing_model_x_deg": 0.3})
    summary = run_inprocess(load_scenario(path), "program")
    assert summary["mae_deg"] == pytest.approx(0.3, abs=0.015)
    assert run_inprocess(load_scenario(path), "fit")["mae_deg"] < 0.03


@pytest.mark.slow
def test_same_seed_same_session(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:20:00+07:00"})
    a = [s.error_deg for s in run(path, seed=5)[1].steps]
    b = [s.error_deg for s in run(path, seed=5)[1].steps]
    c = [s.error_deg for s in run(path, seed=6)[1].steps]
    assert a == b and a != c


def test_unknown_policy_is_a_clear_error():
    with pytest.raises(UnknownPolicyError, match="known: fit, conscan, rl, rl-paper, program, steptrack"):
        make_policy("psychic", 1.0)


def test_agent_rejects_bad_starts_and_keeps_running(memory, tmp_path):
    agent = memory.service("agent", "--sessions", str(tmp_path / "sessions"))
    bus = memory.bus("agent-test")
    good = load_scenario(scenario_file(tmp_path)).to_dict()
    k = Keys(SITE)
    r = bus.request(k.cmd("agent", "start"), AgentStart(scenario=good, policy="psychic"))
    assert isinstance(r, Reply) and not r.accepted and "unknown policy" in r.reason
    broken = dict(good, target={"kind": "comet"})
    r = bus.request(k.cmd("agent", "start"), AgentStart(scenario=broken, policy="fit"))
    assert not r.accepted and "unknown target kind" in r.reason
    r = bus.request(k.cmd("agent", "teleport"), Command(commander=bus.src))
    assert not r.accepted and "unknown verb" in r.reason
    r = bus.request(k.cmd("agent", "stop"), Command(commander=bus.src))
    assert r.accepted and r.reason == "no session running"
    assert agent.core.state()["phase"] == "IDLE" and not (tmp_path / "sessions").exists()
    bus.close()
