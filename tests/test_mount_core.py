"""MountCore without a network: validation, limits, deadband, ownership, watchdog.

The driver here records what it is asked; it stands in for servo boards behind
the same MountDriver interface as the sim driver.
"""

from __future__ import annotations

import threading

import pytest

from services.bus import InlineWorker
from mount_svc.core import MountCore
from mount_svc.drivers.base import DriverError, DriverPose
from shared.config import Config
from shared.protocol.messages import Command, MountGoto, Unreachable
from shared.protocol.schema import SCHEMA_VERSION, SchemaError, decode, encode


class RecordingDriver:
    def __init__(self):
        self.calls = []
        self.pose = DriverPose(0.0, 0.0, 0.0)
        self.fail = False
        self.moved = threading.Event()

    def goto(self, x, y, rx, ry):
        if self.fail:
            raise DriverError("servo fault")
        self.calls.append(("goto", x, y, rx, ry))
        self.pose = DriverPose(self.pose.t + 1.0, x, y)
        self.moved.set()
        return self.pose

    def stop(self):
        self.calls.append(("stop",))

    def read(self):
        return self.pose

    def home(self):
        return None

    def close(self):
        pass


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def core():
    drv = RecordingDriver()
    published = []
    clock = Clock()
    c = MountCore(drv, Config(), published.append, clock=clock)
    c.published, c.drv, c.test_clock = published, drv, clock
    yield c
    c.close()


def wait_motion(core):
    """Wait until the motion worker has drained (a no-op job runs after queued moves)."""
    done = threading.Event()
    core.motion.submit(done.set)
    assert done.wait(5)


def gotos(core):
    return [c for c in core.drv.calls if c[0] == "goto"]


def test_accepted_goto_moves_and_reports_arrival(core):
    r = core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a")
    assert r.accepted and r.cmd_id > 0
    wait_motion(core)
    assert gotos(core) == [("goto", 10.0, 20.0, 0.1, 0.1)]
    last = core.published[-1]
    assert last.arrived and last.cmd_id == r.cmd_id and last.state == "TRACKING"
    assert (last.measured_x_deg, last.measured_y_deg) == (10.0, 20.0)


def test_azel_goto_is_converted_to_xy(core):
    r = core.handle("goto", MountGoto(commander="op", az_deg=125.0, el_deg=63.0, track=False), "op")
    assert r.accepted
    wait_motion(core)
    _, x, y, _, _ = gotos(core)[0]
    assert x == pytest.approx(21.83, abs=0.02) and y == pytest.approx(-16.29, abs=0.02)
    assert core.published[-1].state == "IDLE"


@pytest.mark.parametrize("x,y,why", [
    (86.0, 0.0, "soft limits"),
    (0.0, -85.5, "soft limits"),
    (80.5, 0.0, "below the limit"),     # X = 80.5 at Y = 0 is El 9.5
    (60.0, 70.0, "below the limit"),
])
def test_rejected_positions_never_reach_the_driver(core, x, y, why):
    before = list(core.published)
    r = core.handle("goto", MountGoto(commander="agent/a", x_deg=x, y_deg=y), "agent/a")
    assert not r.accepted and why in r.reason
    assert isinstance(r.data, Unreachable)  # out of reach, not a fault: a tracker waits for the target
    wait_motion(core)
    assert gotos(core) == [] and core.published == before and not core.tracking


@pytest.mark.parametrize("body,field", [
    ({"commander": "a", "x_deg": float("nan"), "y_deg": 0.0}, "x_deg"),
    ({"commander": "a", "x_deg": float("inf"), "y_deg": 0.0}, "x_deg"),
    ({"commander": "a", "x_deg": "10", "y_deg": 0.0}, "x_deg"),
    ({"commander": "a", "x_deg": 1.0, "y_deg": 0.0, "speed": 3}, "speed"),
    ({"commander": "a", "x_deg": 1.0}, "x_deg"),
    ({"commander": "a", "x_deg": 1e6, "y_deg": 0.0}, "x_deg"),
])
def test_malformed_goto_is_a_schema_error_naming_the_field(body, field):
    import msgpack

    payload = msgpack.packb({"v": SCHEMA_VERSION, "type": "mount.goto", "t": 0.0, "src": "a", "seq": 1, "body": body})
    with pytest.raises(SchemaError) as exc:
        decode(payload)
    assert field in str(exc.value)


def test_unknown_verb_and_wrong_message_are_rejected(core):
    assert "unknown verb" in core.handle("fly", Command(commander="a"), "a").reason
    assert not core.handle("goto", Command(commander="a"), "a").accepted
    assert gotos(core) == []


def test_deadband_reports_arrival_without_moving(core):
    core.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0), "a")
    wait_motion(core)
    r = core.handle("goto", MountGoto(commander="a", x_deg=10.0002, y_deg=20.0001), "a")
    assert r.accepted and r.reason == "within deadband"
    wait_motion(core)
    assert len(gotos(core)) == 1
    assert core.published[-1].arrived and core.published[-1].cmd_id == r.cmd_id


def test_tracking_session_belongs_to_its_commander(core):
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a").accepted
    r = core.handle("goto", MountGoto(commander="agent/b", x_deg=11.0, y_deg=20.0), "agent/b")
    assert not r.accepted and "tracking for agent/a" in r.reason
    # Anyone may stop the dish.
    assert core.handle("stop", Command(commander="op"), "cli/op").accepted
    assert not core.tracking and core.published[-1].state == "IDLE"


def test_a_session_is_its_commanders_login_and_src_together(core):
    """The login a command is signed with (by/<login>, vouched for by a secured router) and the src it
    claims: another login under the commander's src neither steers the session nor feeds its watchdog."""
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a", "agent").accepted
    wait_motion(core)
    moves = len(gotos(core))
    r = core.handle("goto", MountGoto(commander="agent/a", x_deg=3.0, y_deg=20.0), "agent/a", "operator")
    assert not r.accepted and "login agent" in r.reason and "login operator" in r.reason, r.reason
    wait_motion(core)
    assert len(gotos(core)) == moves and core.snap.commanded == (10.0, 20.0)
    core.test_clock.t += 2.5
    assert core.handle("heartbeat", Command(commander="agent/a"), "agent/a", "operator").accepted
    core.test_clock.t += 1.0
    core.watchdog_check()  # 3.5 s since the agent's own goto: the operator's heartbeat did not count
    assert not core.tracking and "watchdog" in core.published[-1].reason
    # The agent, signed as itself, is the commander again after the stop; its own next goto is taken.
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=11.0, y_deg=20.0), "agent/a", "agent").accepted
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=11.5, y_deg=20.0), "agent/a", "agent").accepted


def test_watchdog_stops_a_silent_commander(core):
    core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a")
    wait_motion(core)
    core.test_clock.t += 2.0
    core.watchdog_check()
    assert core.tracking  # 2 s < watchdog_s = 3 s
    assert core.handle("heartbeat", Command(commander="agent/a"), "agent/a").accepted
    core.test_clock.t += 2.5
    core.watchdog_check()
    assert core.tracking  # the heartbeat reset it
    core.test_clock.t += 3.5
    core.watchdog_check()
    assert not core.tracking and ("stop",) in core.drv.calls
    assert "watchdog" in core.published[-1].reason and core.published[-1].state == "IDLE"


def test_commander_leaving_the_bus_stops_the_dish(core):
    core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a")
    wait_motion(core)
    core.commander_gone("agent/other")
    assert core.tracking
    core.commander_gone("agent/a")
    assert not core.tracking and "left the bus" in core.published[-1].reason


def test_stop_voids_queued_motions(core):
    core.drv.fail = False
    block = threading.Event()
    core.motion.submit(block.wait)  # hold the motion worker so gotos queue up
    for x in (10.0, 11.0, 12.0):
        core.handle("goto", MountGoto(commander="a", x_deg=x, y_deg=20.0), "a")
    core.handle("stop", Command(commander="a"), "a")
    block.set()
    wait_motion(core)
    assert gotos(core) == []


def test_driver_fault_enters_fault_and_blocks_gotos_until_cleared(core):
    core.drv.fail = True
    core.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0), "a")
    wait_motion(core)
    assert core.published[-1].state == "FAULT"
    r = core.handle("goto", MountGoto(commander="a", x_deg=11.0, y_deg=20.0), "a")
    assert not r.accepted and "FAULT" in r.reason
    core.drv.fail = False
    assert core.handle("stop", Command(commander="a"), "a").accepted
    assert core.published[-1].state == "IDLE"
    assert core.handle("goto", MountGoto(commander="a", x_deg=11.0, y_deg=20.0), "a").accepted


def test_stow_goes_to_zenith_and_reports_stowed(core):
    core.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0), "a")
    r = core.handle("stow", Command(commander="a"), "a")
    assert r.accepted
    wait_motion(core)
    assert gotos(core)[-1][1:3] == (0.0, 0.0)
    assert core.published[-1].state == "STOWED" and core.published[-1].arrived


def test_messages_round_trip_through_the_envelope():
    m = MountGoto(commander="a", x_deg=1.5, y_deg=-2.0)
    env, back = decode(encode(m, src="agent/x", seq=7, t=123.0))
    assert back == m and env.src == "agent/x" and env.seq == 7


def test_a_driver_missing_at_start_is_picked_up_when_it_answers():
    drv = RecordingDriver()
    drv.read_fails = True
    original = drv.read

    def read():
        if drv.read_fails:
            raise DriverError("no link")
        return original()

    drv.read = read
    published = []
    clock = Clock()
    c = MountCore(drv, Config(), published.append, clock=clock)
    assert c.snap.state == "FAULT"
    c.watchdog_check()
    assert c.snap.state == "FAULT"
    drv.read_fails = False
    clock.t += 1.5
    c.watchdog_check()
    assert c.snap.state == "IDLE" and published[-1].reason == "driver connected"
    c.close()


def test_a_stop_the_driver_did_not_take_is_sent_again_until_it_does(core):
    """A watchdog halt whose stop cannot reach the driver (its link congested or down) leaves the
    mount in FAULT; the watchdog sends the stop again each second, and the mount is IDLE, not
    tracking, once the driver takes it."""
    r = core.handle("goto", MountGoto(commander="agent/a", x_deg=5.0, y_deg=20.0), "agent/a")
    wait_motion(core)
    assert r.accepted and core.tracking
    refusing = [True]
    stops = []

    def stop():
        stops.append(core.test_clock.t)
        if refusing[0]:
            raise DriverError("sim mount link: no answer")

    core.drv.stop = stop
    core.commander_gone("agent/a")
    assert core.snap.state == "FAULT" and "left the bus" in core.snap.reason and not core.tracking
    core.test_clock.t += 0.5
    core.watchdog_check()  # within the second: not yet
    assert len(stops) == 1
    core.test_clock.t += 1.0
    core.watchdog_check()  # still refused: still FAULT
    assert len(stops) == 2 and core.snap.state == "FAULT"
    refusing[0] = False
    core.test_clock.t += 1.0
    core.watchdog_check()
    assert len(stops) == 3 and core.snap.state == "IDLE" and "left the bus" in core.snap.reason
    assert gotos(core) == [("goto", 5.0, 20.0, core.mount.rate_x_deg_s, core.mount.rate_y_deg_s)]  # nothing moved


def test_the_kind_of_fault_not_its_text_decides_what_the_watchdog_does(core):
    """A lost link is asked again each second and cleared when it answers; a rotator that refused
    waits for a person, even when its own error's text reads like a lost link."""
    from shared.protocol.states import MountFault as Fault
    from mount_svc.drivers.base import LinkDown

    for x, error, kind in ((5.0, LinkDown("no answer"), Fault.LINK),
                           (-5.0, DriverError("driver not answering: limit"), Fault.HARDWARE)):
        core.handle("stop", Command(commander="operator/o"), "operator/o")
        core.drv.goto = lambda *a, error=error: (_ for _ in ()).throw(error)
        assert core.handle("goto", MountGoto(commander="agent/a", x_deg=x, y_deg=20.0), "agent/a").accepted
        wait_motion(core)
        assert core.snap.state == "FAULT" and core.snap.fault is kind
        reads = []
        core.drv.read = lambda: reads.append(1) or DriverPose(0.0, 5.0, 20.0)
        core.test_clock.t += 1.5
        core.watchdog_check()
        if kind is Fault.LINK:
            assert reads and core.snap.state == "IDLE" and core.snap.fault is Fault.NONE
        else:
            assert not reads and core.snap.state == "FAULT" and core.snap.fault is Fault.HARDWARE
            core.handle("stop", Command(commander="operator/o"), "operator/o")  # a person clears it
            assert core.snap.state == "IDLE" and core.snap.fault is Fault.NONE


class DriftingDriver(RecordingDriver):
    follows_drift = True

    def goto(self, x, y, rx, ry, drift=None):
        pose = super().goto(x, y, rx, ry)
        self.calls[-1] = ("goto", x, y, rx, ry, drift)
        return pose


def test_a_goto_with_a_sky_rate_drives_on_at_the_axes_rate_where_the_driver_can():
    drv = DriftingDriver()
    c = MountCore(drv, Config(), lambda st: None, clock=Clock())
    try:
        r = c.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0, rate_x_deg_s=0.5, rate_y_deg_s=-0.2), "a")
        assert r.accepted
        wait_motion(c)
        (call,) = [k for k in drv.calls if k[0] == "goto"]
        assert call[5] == pytest.approx((0.5, -0.2))  # X/Y axes: the sky rate itself
        # The dish is moving on, so a goto to the point it was sent to is a move, not the deadband.
        c.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0), "a")
        wait_motion(c)
        assert len([k for k in drv.calls if k[0] == "goto"]) == 2
    finally:
        c.close()


def test_the_encoders_of_a_dish_moving_on_are_published_every_drift_report_s():
    # A dwell on the move: between commands the dish follows the goto's rate, and its telemetry with it
    # (before, mount/tm/state kept the arrival's reading until the next command).
    drv, clock, published = DriftingDriver(), Clock(), []
    c = MountCore(drv, Config(), published.append, clock=clock, motion=InlineWorker())
    assert c.mount.drift_report_s == 0.5
    c.report_drift()
    assert published == []  # nothing moving on: nothing read
    c.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0, rate_x_deg_s=0.5, rate_y_deg_s=-0.2), "a")
    n, arrival = len(published), published[-1]
    clock.t += 0.4
    c.report_drift()
    assert len(published) == n  # not yet
    clock.t += 0.2
    drv.pose = DriverPose(drv.pose.t + 0.6, 10.3, 19.88)  # where the encoders have gone
    c.report_drift()
    st = published[-1]
    assert len(published) == n + 1 and (st.measured_x_deg, st.measured_y_deg) == (10.3, 19.88)
    assert st.cmd_id == arrival.cmd_id and st.arrived and st.state == arrival.state  # the same command's
    c.handle("stop", Command(commander="a"), "a")
    clock.t += 1.0
    n = len(published)
    c.report_drift()
    assert len(published) == n  # a stop ended the drift
    c.close()


def test_a_driver_that_cannot_follow_a_rate_is_asked_to_move_as_before(core):
    r = core.handle("goto", MountGoto(commander="a", x_deg=10.0, y_deg=20.0, rate_x_deg_s=0.5, rate_y_deg_s=0.1), "a")
    assert r.accepted
    wait_motion(core)
    assert gotos(core)[0] == ("goto", 10.0, 20.0, 0.1, 0.1)


@pytest.mark.parametrize("body,why", [
    ({"commander": "a", "x_deg": 1.0, "y_deg": 0.0, "rate_x_deg_s": 0.1}, "give both rate_x_deg_s and rate_y_deg_s"),
    ({"commander": "a", "az_deg": 10.0, "el_deg": 40.0, "rate_x_deg_s": 0.1, "rate_y_deg_s": 0.1}, "go with x_deg"),
    ({"commander": "a", "x_deg": 1.0, "y_deg": 0.0, "rate_x_deg_s": 20.0, "rate_y_deg_s": 0.1}, "rate_x_deg_s"),
])
def test_a_goto_rate_that_does_not_hold_together_is_a_schema_error(body, why):
    import msgpack

    payload = msgpack.packb({"v": SCHEMA_VERSION, "type": "mount.goto", "t": 0.0, "src": "a", "seq": 1, "body": body})
    with pytest.raises(SchemaError, match=why):
        decode(payload)


def test_a_session_someone_else_stopped_is_not_resumed_by_its_next_goto(core):
    """Before, a stop from a person (rotctl S through beamlock rotctld) halted the dish and the session's next
    tracking goto took it back as if nothing had happened; now that goto is refused, saying who stopped it."""
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=10.0, y_deg=20.0), "agent/a", "agent").accepted
    wait_motion(core)
    assert core.handle("stop", Command(commander="rotctld/x", reason="rotctld client"), "rotctld/x", "operator").accepted
    assert not core.tracking
    r = core.handle("goto", MountGoto(commander="agent/a", x_deg=10.5, y_deg=20.0), "agent/a", "agent")
    assert not r.accepted and "stopped by rotctld/x" in r.reason and "stop from rotctld/x" in r.reason, r.reason
    # Anyone else may command the idle dish; the commander's own stop (a new session) clears it.
    assert core.handle("goto", MountGoto(commander="op", x_deg=1.0, y_deg=2.0, track=False), "cli/op", "operator").accepted
    assert core.handle("stop", Command(commander="agent/a", reason="new session"), "agent/a", "agent").accepted
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=10.5, y_deg=20.0), "agent/a", "agent").accepted
    # The commander's own stop during its session interrupts nothing.
    assert core.handle("stop", Command(commander="agent/a"), "agent/a", "agent").accepted
    assert core.handle("goto", MountGoto(commander="agent/a", x_deg=11.0, y_deg=20.0), "agent/a", "agent").accepted
