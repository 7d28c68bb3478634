"""Program track with offsets (agent_svc/frame.py, [agent] program_track) and the WAIT phase: a
satellite pass followed on its ephemeris, the closed loop on the offset, and a target out of the
mount's reach waited out instead of ending the session."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent_svc.frame import EphemerisFrame, SkyFrame
from beamlock.inprocess import run_inprocess
from shared.config import ConfigError
from shared.paths import SCENARIOS
from shared.physics import coords
from shared.scenario import from_dict, load_scenario


def test_the_ephemeris_frame_is_an_offset_on_the_ephemeris_and_back():
    path = lambda t: (10.0 + 0.9 * t, 40.0 - 0.3 * t)  # a target crossing the sky at ~1 deg/s
    frame = EphemerisFrame(path)
    for t, (u, v) in ((0.0, (0.3, -0.1)), (20.0, (0.0, 0.0)), (41.5, (-1.2, 0.8))):
        x, y = frame.to_sky(u, v, t)
        assert coords.separation_deg(x, y, *path(t)) == pytest.approx(np.hypot(u, v), rel=1e-3)  # gnomonic
        assert frame.to_policy(x, y, t) == pytest.approx((u, v), abs=1e-9)
    assert frame.to_policy(*path(7.0), 7.0) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert SkyFrame().to_sky(1.5, 2.5, 3.0) == (1.5, 2.5) == SkyFrame().to_policy(1.5, 2.5, 3.0)


def test_the_frame_asks_the_ephemeris_once_a_time():
    asked = []
    frame = EphemerisFrame(lambda t: asked.append(t) or (0.0, 45.0), cache_size=2)
    for t in (1.0, 1.0, 2.0, 1.0, 3.0, 1.0):
        frame.to_sky(0.1, 0.1, t)
    assert asked == [1.0, 2.0, 3.0, 1.0]  # the oldest time was let go for the third


def test_program_track_needs_the_ephemeris():
    raw = {"scenario": {"start": "2026-03-15T16:52:00+00:00", "end": "+10min"}, "target": {"kind": "catalog", "name": "M33"},
           "agent": {"program_track": True, "knowledge": "start"}}
    with pytest.raises(ConfigError, match='program_track follows the ephemeris: it needs knowledge = "ephemeris"'):
        from_dict(raw)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["program", "conscan", "rl"])
def test_an_iss_class_pass_is_tracked_on_the_xy_mount(policy):
    # Before program track every policy ended STOPPED with 0 steps (the slew was refused below the mask).
    r = run_inprocess(load_scenario(SCENARIOS / "leo-xy.toml"), policy, 1)
    assert r["phase"] == "DONE" and r["scored_steps"] >= 20 and r["wait_s"] == 0.0
    if policy == "program":  # open loop: its error is the pointing model's 0.316 deg, not lag
        assert abs(r["mae_deg"] - np.hypot(0.3, 0.1)) < 0.02
    else:
        assert r["mae_deg"] < 0.05 and r["efficiency"] > 0.85


def _wide_keyhole():
    # A 15 deg keyhole: the pass (culminating at 77.4 deg) is out of reach above 75 deg for ~30 s.
    sc = load_scenario(SCENARIOS / "leo-azel.toml")
    mount = dataclasses.replace(sc.config.mount, keyhole_deg=15.0)
    return dataclasses.replace(sc, config=dataclasses.replace(sc.config, mount=mount))


@pytest.mark.slow
def test_a_target_in_the_keyhole_is_waited_out_not_the_end_of_the_session():
    # The planned crossing meets the pass a moment before it leaves the keyhole: the goto is refused,
    # and the session waits until the path is back in reach (1 s), not a whole step (14 s, before).
    r = run_inprocess(_wide_keyhole(), "conscan", 1)
    assert r["phase"] == "DONE" and r["message"] == "target set below the elevation limit"
    (wait,) = r["waits"]
    assert "zenith keyhole" in wait["why"] and 0.0 < wait["seconds"] == r["wait_s"] <= 5.0
    steps = r["_result"].steps
    after = [s for s in steps if s.t > wait["t"] + wait["seconds"]]
    assert after[0].t - (wait["t"] + wait["seconds"]) < 8.0  # the next step at once
    assert len(after) >= 10 and max(s.error_deg for s in after) < 0.1  # tracking resumed on the offset


@pytest.mark.slow
def test_a_target_out_of_reach_is_waited_for_where_its_path_comes_back(monkeypatch):
    # The same keyhole with no crossing planned (as for a path the session did not foresee): the goto
    # into it is refused, and the dish goes to where the path (with the offset) leaves the keyhole,
    # across the zenith, and waits there.  Before, it held where it was refused: it waited 28 s, its
    # next step came 53 s after the wait began, 0.71 deg off, across the azimuth's swing.
    import agent_svc.session

    monkeypatch.setattr(agent_svc.session, "keyhole_passes", lambda scenario: None)
    r = run_inprocess(_wide_keyhole(), "conscan", 1)
    assert r["phase"] == "DONE" and "crossings" not in r  # no pass planned
    (wait,) = r["waits"]
    assert "zenith keyhole" in wait["why"] and wait["seconds"] < 20.0
    after = [s for s in r["_result"].steps if s.t > wait["t"] + wait["seconds"]]
    assert after[0].t - wait["t"] < 30.0 and after[0].error_deg < 0.1
    assert r["max_deg"] < 0.1 and r["efficiency"] > 0.93


@pytest.mark.slow
def test_the_summary_gives_the_keyhole_gap_and_the_errors_outside_it():
    # A pass 1.5 deg from the zenith on an Az/El mount at 0.1 deg/s: for 523 s the azimuth would have
    # to turn faster than that (beamlock passes says so too), and crossing it costs at least 1370 s
    # out of the beam (leave the target, slew, meet it).  The session crosses that way: before the
    # planned crossing it followed the target until it was lost, and took 1495 s.
    r = run_inprocess(load_scenario(SCENARIOS / "meo-zenith.toml"), "conscan", 1)
    assert r["phase"] == "DONE" and r["efficiency"] >= 0.85
    assert 480.0 < r["keyhole_s"] < 560.0 and r["keyhole_min_gap_s"] == pytest.approx(1370.0, abs=10.0)
    (crossing,) = r["crossings"]
    steps = r["_result"].steps
    before = [s for s in steps if s.t <= crossing["left"]]
    step_s = before[-1].t - before[-2].t  # the session leaves rather than start a step that would end too late
    assert r["keyhole_min_gap_s"] <= r["keyhole_gap_s"] <= r["keyhole_min_gap_s"] + step_s
    assert crossing["met"] == pytest.approx(crossing["planned"][1], abs=1.0)
    assert r["mae_outside_gap_deg"] <= 0.05
    (reacquired,) = r["reacquire_error_deg"]  # the first step after the crossing is on the target again
    assert reacquired < 0.5 * load_scenario(SCENARIOS / "meo-zenith.toml").config.sim.beamwidth_deg
    # An X-Y mount has no keyhole: no such figures.
    assert "keyhole_s" not in run_inprocess(load_scenario(SCENARIOS / "leo-xy.toml"), "program", 1)


def test_the_move_lead_is_learnt_as_a_line_in_servo_time_and_is_the_measured_one_in_paper_timing():
    from agent_svc.lead import MoveLead
    from shared.config import MountConfig

    lead = MoveLead(MountConfig(geometry="azel", rate_az_deg_s=6.0, rate_el_deg_s=3.0))
    here, there = (coords.azel_to_xy(100.0, el) for el in (40.0, 43.0))
    assert lead.servo_s(here, there) == pytest.approx(1.0, rel=1e-6)  # 3 deg of elevation at 3 deg/s
    assert lead.servo_s(here, (0.0, 0.0)) is None  # the zenith: in the keyhole
    assert lead.lead_s(2.0, measured_s=2.5) == 2.5  # nothing learnt yet: the measured lead
    for servo_s in (0.1, 0.4, 0.9, 1.6, 2.5, 3.6):  # the paper's timing: every move the same time
        lead.fold(servo_s, 3.0)
    assert lead.lead_s(5.0, measured_s=3.0) == 3.0
    learnt = MoveLead(MountConfig())
    for servo_s in (0.1, 0.4, 0.9, 1.6, 2.5, 3.6):  # servo timing: half a dwell and settling, plus the travel
        learnt.fold(servo_s, 0.7 + servo_s)
    assert learnt.lead_s(8.0, measured_s=3.0) == pytest.approx(8.7, rel=1e-9)
    learnt.fold(None, 5.0)  # a move out of reach, or a lead that is no time, teaches nothing
    learnt.fold(1.0, float("nan"))
    assert learnt.lead_s(8.0, measured_s=3.0) == pytest.approx(8.7, rel=1e-9)


@pytest.mark.slow
def test_an_iss_class_pass_is_tracked_on_an_az_el_rotator():
    # Servo timing at a G-5500's rates: near culmination a move needs tens of degrees of azimuth, and
    # the lead each move aims ahead by is learnt from the moves (before it: MAE 0.084 deg, max 0.94).
    sc = load_scenario(SCENARIOS / "leo-azel.toml")
    best = max((run_inprocess(sc, p, 1) for p in ("conscan", "rl")), key=lambda r: r["efficiency"])
    assert best["phase"] == "DONE" and best["efficiency"] >= 0.85 and best["mae_deg"] <= 0.05
    program = run_inprocess(sc, "program", 1)
    # Open loop, its error is the pointing model's on the sky: 0.3 deg of azimuth is 0.3 cos(El) across.
    model = [np.hypot(0.3 * np.cos(np.radians(float(coords.xy_to_azel(s.true_x_deg, s.true_y_deg)[1]))), 0.1)
             for s in program["_result"].steps]
    assert max(abs(s.error_deg - m) for s, m in zip(program["_result"].steps, model)) < 0.02


def test_a_move_is_timed_on_the_cable_wraps_turn_the_dish_is_on():
    # On a 0-450 deg wrap at 6 deg/s, a dish at azimuth 440 sent on to 489 (= 129) must unwrap: 311 deg.
    from agent_svc.lead import MoveLead
    from shared.config import MountConfig

    lead = MoveLead(MountConfig(geometry="azel", rate_az_deg_s=6.0, rate_el_deg_s=3.0))
    here, there = coords.azel_to_xy(80.0, 30.0), coords.azel_to_xy(129.0, 30.0)
    assert lead.servo_s(here, there) == pytest.approx(49.0 / 6.0, rel=1e-6)  # from the lowest turn: no unwrap
    assert lead.servo_s(here, there, near=(440.0, 30.0)) == pytest.approx(311.0 / 6.0, rel=1e-6)


def _southern_pass(**mount):
    # The same ISS-class orbit from 34 S, a pass through the north (azimuth 322 -> 45 -> 129).
    import datetime as dt

    base = load_scenario(SCENARIOS / "leo-azel.toml")
    site = dataclasses.replace(base.config.site, name="capetown", lat_deg=-33.92, lon_deg=18.42, height_m=10.0)
    t0 = dt.datetime(2026, 3, 16, 0, 52, tzinfo=dt.timezone.utc).timestamp()
    config = dataclasses.replace(base.config, site=site, mount=dataclasses.replace(base.config.mount, **mount))
    return dataclasses.replace(base, config=config, t_start=t0, t_end=t0 + 600)


@pytest.mark.slow
def test_a_pass_that_must_unwrap_the_cable_is_followed_on_after_the_unwrap():
    # On a 0-450 deg wrap no turn holds the southern pass (beamlock passes says "unwrap needed"), so
    # mid-pass the dish swings 360 deg back.  Before, the lagging dish dragged the offset and
    # `program` stayed ~30 deg off for the rest of the pass (one max_step_deg a step back).
    sc = _southern_pass()
    conscan = run_inprocess(sc, "conscan", 1)
    assert conscan["phase"] == "DONE" and conscan["max_deg"] < 0.5 and conscan["efficiency"] > 0.9
    program = run_inprocess(sc, "program", 1)
    errors = [s.error_deg for s in program["_result"].steps]
    unwrap = max(range(len(errors)), key=errors.__getitem__)  # the dwell taken as the dish swung round
    assert errors[unwrap] > 10.0 and len(errors) - unwrap > 10
    assert max(errors[unwrap + 5:]) < 0.5  # back on the pointing model's error within five steps


@pytest.mark.slow
def test_a_pass_is_met_on_the_turn_of_the_cable_wrap_that_holds_it(monkeypatch):
    # On a -180..450 deg wrap the pass (azimuth 320 -> 233 -> 147 deg) is met from the stow at az 0;
    # the turn nearest the dish is -40, from where it would run past -180 and unwrap mid-pass.  The
    # session plans the meeting on the turn that holds the pass (agent_svc/wrap.py): no unwrap.
    from mount_svc.core import MountCore

    sc = load_scenario(SCENARIOS / "leo-azel.toml")
    mount = dataclasses.replace(sc.config.mount, az_min_deg=-180.0)
    sc = dataclasses.replace(sc, config=dataclasses.replace(sc.config, mount=mount))
    sent, queue = [], MountCore._queue_motion
    monkeypatch.setattr(MountCore, "_queue_motion", lambda self, cmd_id, axes, final, why, *a: (
        sent.append((why, axes[0])), queue(self, cmd_id, axes, final, why, *a))[1])
    r = run_inprocess(sc, "conscan", 1)
    assert r["phase"] == "DONE" and r["scored_steps"] >= 40
    azimuths = [az for why, az in sent if why == "goto"]
    assert 140.0 < min(azimuths) and max(azimuths) < 325.0, (min(azimuths), max(azimuths))
    assert max(abs(np.diff(azimuths))) < 20.0  # no unwrap: every move a step's
    assert r["max_deg"] < 0.15 and r["efficiency"] > 0.93


@pytest.mark.slow
def test_program_track_runs_with_a_pointing_model(tmp_path):
    # The pointing model's telescope wraps the session's: it passed a goto on without its rate, and
    # every program-tracked session with [agent] pointing_model ended in a TypeError.
    sc = load_scenario(SCENARIOS / "leo-xy.toml")
    sc = dataclasses.replace(sc, agent=dataclasses.replace(sc.agent, pointing_model="leo-test"))
    r = run_inprocess(sc, "conscan", 1, sessions=tmp_path)
    assert r["phase"] == "DONE" and r["scored_steps"] >= 20 and r["efficiency"] > 0.85
    assert (tmp_path / "leo-test").exists() and " samples from 1 session(s)" in r["pointing_model"]  # and it learnt


@pytest.mark.slow
def test_a_rotator_with_180_deg_of_elevation_takes_that_pass_over_the_top_without_an_unwrap(monkeypatch):
    # With el_max_deg = 180 the pass is met flipped (azimuth 142 -> 309, elevation 180 - El), the
    # side of the wrap that holds it (beamlock passes: "wrap flip"); upright, program's dwell taken
    # during the unwrap was 81.7 deg off and conscan's worst 0.19 deg.
    from mount_svc.core import MountCore

    sent, queue = [], MountCore._queue_motion
    monkeypatch.setattr(MountCore, "_queue_motion", lambda self, cmd_id, axes, final, why, *a: (
        sent.append((why, axes)), queue(self, cmd_id, axes, final, why, *a))[1])
    sc = _southern_pass(el_max_deg=180.0)
    for policy, max_deg in (("conscan", 0.1), ("program", 0.4)):
        sent.clear()
        r = run_inprocess(sc, policy, 1)
        assert r["phase"] == "DONE" and r["max_deg"] < max_deg and r["scored_steps"] >= 40, (policy, r["max_deg"])
        tracked = [axes for why, axes in sent if why == "goto"]
        assert all(135.0 < az < 315.0 and 100.0 < el < 175.0 for az, el in tracked)  # over the top, all along
        assert max(abs(np.diff([az for az, _ in tracked]))) < 20.0
