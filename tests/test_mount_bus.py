"""The mount service over the bus (in memory), with the simulator service as its hardware:
bad commands change nothing, a valid goto arrives, and the watchdog stops the dish when its
commander leaves the bus or goes silent.  The same with real processes and a real router,
for a killed and a hung agent, is in test_watchdog_e2e.py."""

from __future__ import annotations

import time

import msgpack
import pytest

from conftest import SITE, Collector, scenario_file, wait_until
from shared.protocol import keys as keymod
from shared.protocol.keys import Keys
from shared.protocol.messages import Command, MountGoto, Reply, ServiceState
from shared.scenario import load_scenario
from shared.protocol.schema import SCHEMA_VERSION, decode

KEYS = Keys(SITE)


def raw_query(transport, key: str, payload: bytes | None):
    replies = [r.payload for r in transport.get(key, payload, 5.0) if r.payload is not None]
    assert replies, f"no reply on {key}"
    _, msg = decode(replies[0])
    return msg


def sim_moves(transport) -> int:
    st = raw_query(transport, KEYS.state("sim"), None)
    assert isinstance(st, ServiceState)
    return st.state["moves"]


@pytest.fixture(scope="module")
def mount_stack(module_memory):
    module_memory.service("sim")
    module_memory.service("mount")
    return module_memory


def envelope(body: dict, mtype: str = "mount.goto") -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, "type": mtype, "t": 0.0, "src": "cli/test", "seq": 1, "body": body})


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
    # a valid goto on the key without by/<login>: who sends it is not said
    ("goto/unsigned", envelope({"commander": "t", "x_deg": 5.0, "y_deg": 10.0}), "names its sender's login"),
]


@pytest.mark.parametrize("verb,payload,reason", BAD, ids=[b[2] for b in BAD])
def test_rejected_commands_do_not_move_the_dish(mount_stack, verb, payload, reason):
    t = mount_stack.transport()
    moves = sim_moves(t)
    key = KEYS.cmd("mount", verb.removesuffix("/unsigned"))
    reply = raw_query(t, key if verb.endswith("/unsigned") else keymod.signed(key, "cli"), payload)
    assert isinstance(reply, Reply) and not reply.accepted
    assert reason in reply.reason
    st = raw_query(t, KEYS.state("mount"), None).state
    assert st["state"] in ("IDLE", "STOWED") and not st["tracking"]
    assert sim_moves(t) == moves


def test_a_valid_goto_moves_and_arrives(mount_stack):
    bus = mount_stack.bus("goto-test")
    states = Collector(bus.transport, KEYS.tm("mount", "state"))
    moves = sim_moves(bus.transport)
    r = bus.request(KEYS.cmd("mount", "goto"), MountGoto(commander=bus.src, x_deg=5.0, y_deg=10.0, track=False))
    assert r.accepted
    st = states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived, what="arrival")
    assert st.measured_x_deg == pytest.approx(5.0, abs=0.05) and st.measured_y_deg == pytest.approx(10.0, abs=0.05)
    assert sim_moves(bus.transport) == moves + 1
    assert bus.request(KEYS.cmd("mount", "stow"), Command(commander=bus.src)).accepted
    states.wait_for(lambda m: m.state == "STOWED", what="stowed")
    states.close()
    bus.close()


@pytest.fixture
def tracking_stack(memory, tmp_path):
    # The mount's watchdog at 1 s (scenario [mount]); the sim paced at 500x real time, so the
    # slew from stow takes ~1 s of wall time and then the session is mid-track.
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T03:00:00+07:00"},
                         mount={"watchdog_s": 1.0})
    memory.service("sim", "--speed", "500", "--scenario", str(path), "--config", str(path))
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name, "--config", str(path), *(["--sessions", str(tmp_path)] if name == "agent" else []))
    return memory, load_scenario(path)


def start_session(memory, scenario):
    from services.control import start_track

    bus = memory.bus("watchdog-test")
    states = Collector(bus.transport, KEYS.tm("mount", "state"))
    start_track(bus, scenario, "fit", 1, "watchdog-test")
    states.wait_for(lambda m: m.state == "TRACKING", timeout=30, what="a tracking mount")
    return bus, states


def assert_nothing_moves(transport, for_s: float = 0.5) -> None:
    wait_until(lambda: raw_query(transport, KEYS.state("mount"), None).state["state"] == "IDLE", 5, "mount idle")
    moves = sim_moves(transport)
    deadline = time.monotonic() + for_s
    while time.monotonic() < deadline:
        assert sim_moves(transport) == moves


def test_watchdog_stops_the_dish_when_the_commander_leaves_the_bus(tracking_stack):
    memory, scenario = tracking_stack
    bus, states = start_session(memory, scenario)
    left = time.monotonic()
    memory.running["agent"].runtime.transport.close()  # the agent's link goes, and its token with it
    halt = states.wait_for(lambda m: "left the bus" in m.reason, timeout=2.0, what="the watchdog's stop")
    assert halt.state == "IDLE" and time.monotonic() - left < 2.0
    assert_nothing_moves(bus.transport)
    states.close()


def test_watchdog_stops_the_dish_when_the_commander_goes_silent(memory, tmp_path):
    # A commander that starts tracking and then sends nothing: no heartbeat, token still there.
    path = scenario_file(tmp_path, mount={"watchdog_s": 1.0})
    memory.service("sim", "--scenario", str(path), "--config", str(path))
    memory.service("mount", "--config", str(path))
    bus = memory.bus("silent-commander")
    states = Collector(bus.transport, KEYS.tm("mount", "state"))
    r = bus.request(KEYS.cmd("mount", "goto"), MountGoto(commander=bus.src, x_deg=5.0, y_deg=10.0, track=True))
    states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.state == "TRACKING", what="tracking")
    silent = time.monotonic()
    halt = states.wait_for(lambda m: "silent for more than 1 s" in m.reason, timeout=5.0, what="the watchdog's stop")
    assert halt.state == "IDLE" and 0.9 <= time.monotonic() - silent < 5.0
    # Another commander may now use the mount: the session was ended, not just paused.
    other = memory.bus("next-commander")
    assert other.request(KEYS.cmd("mount", "goto"), MountGoto(commander=other.src, x_deg=6.0, y_deg=10.0)).accepted
    states.close()


def test_a_dish_moving_on_at_a_gotos_rate_has_its_encoders_published_between_commands(memory, tmp_path):
    # Program track's dwell on the move, on a sim paced at real time: after the goto arrives the
    # telemetry follows the dish through the dwells (every [mount] drift_report_s, 0.5 s), with the
    # goto's cmd_id; a stop ends it.  Before, mount/tm/state kept the arrival's reading until the
    # next command.
    from shared.protocol.messages import DwellRequest

    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T03:00:00+07:00"})
    memory.service("sim", "--speed", "1", "--scenario", str(path), "--config", str(path))
    memory.service("mount", "--config", str(path))
    memory.service("sdr", "--config", str(path))
    bus = memory.bus("drift-test")
    states = Collector(bus.transport, KEYS.tm("mount", "state"))
    r = bus.request(KEYS.cmd("mount", "goto"), MountGoto(commander=bus.src, x_deg=0.05, y_deg=0.05, track=False,
                                                          rate_x_deg_s=0.02, rate_y_deg_s=0.0))
    assert r.accepted
    arrival = states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived, what="arrival")
    for _ in range(3):  # the sim's clock runs through its dwells, as a session's does
        bus.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=1.0), timeout=10)
    later = states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived and m.hw_t >= arrival.hw_t + 1.5,
                            timeout=10, what="readings through the dwells")
    assert later.measured_x_deg - arrival.measured_x_deg == pytest.approx(0.02 * (later.hw_t - arrival.hw_t), abs=2e-3)
    assert later.measured_y_deg == pytest.approx(arrival.measured_y_deg, abs=1e-3)
    assert bus.request(KEYS.cmd("mount", "stop"), Command(commander=bus.src)).accepted
    stopped = states.wait_for(lambda m: m.state == "IDLE" and m.cmd_id != r.cmd_id, what="the stop")
    n = len(states.items)
    time.sleep(1.2)  # what must not happen in it: a reading after the stop
    assert states.items[n:] == []
    states.close()
    bus.close()
