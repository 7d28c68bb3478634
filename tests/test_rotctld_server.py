"""`beamlock rotctld`: the mount behind Hamlib's rotctld protocol, read and commanded by Hamlib's
own client (`rotctl -m 2`, the "NET rotctl" model Gpredict and SatNOGS use too)."""

from __future__ import annotations

import subprocess
import threading

import pytest

from beamlock.rotctld import BusMountLink, RotctlProtocol, serve
from conftest import SITE, scenario_file, wait_until


class FakeLink:
    def __init__(self):
        self.pos = (123.456, 45.5)
        self.sent = []
        self.refuse = None
        self.why = None

    def position(self):
        return None if self.why else self.pos

    def problem(self):
        return self.why

    def limits(self):
        return {"min_az": 0.0, "max_az": 450.0, "min_el": 10.0, "max_el": 90.0}

    def goto(self, az, el, near_az_deg=None):
        self.sent.append(("goto", az, el) if near_az_deg is None else ("goto", az, el, near_az_deg))
        return self.refuse

    def stop(self):
        self.sent.append(("stop",))

    def park(self):
        self.sent.append(("park",))


def test_the_protocol_in_plain_and_extended_form():
    link = FakeLink()
    proto = RotctlProtocol(link, allow_commands=True, info="beamlock mount at x")
    assert proto.handle("p\n") == ("123.46\n45.50\n", False)
    assert proto.handle("+p") == ("get_pos:\nAzimuth: 123.46\nElevation: 45.50\nRPRT 0\n", False)
    assert proto.handle("\\get_pos") == ("123.46\n45.50\n", False)
    assert proto.handle("P 10.5 20") == ("RPRT 0\n", False) and link.sent[-1] == ("goto", 10.5, 20.0)
    assert proto.handle("+\\set_pos 11 21") == ("set_pos:\nRPRT 0\n", False)
    # Over the top (a client in flip mode): the same direction, on the mount's flipped side.
    assert proto.handle("P 322 150") == ("RPRT 0\n", False) and link.sent[-1] == ("goto", 142.0, 30.0, 322.0)
    assert proto.handle("P 10 181") == ("RPRT 0\n", False) and link.sent[-1] == ("goto", 10.0, 181.0)  # the mount's to refuse
    assert proto.handle("S") == ("RPRT 0\n", False) and link.sent[-1] == ("stop",)
    assert proto.handle("K") == ("RPRT 0\n", False) and link.sent[-1] == ("park",)
    assert proto.handle("_") == ("beamlock mount at x\n", False)
    dump, _ = proto.handle("\\dump_state")
    assert dump.startswith("1\n2\nmin_az=0.000000\nmax_az=450.000000\nmin_el=10.000000") and dump.endswith("done\n")
    assert proto.handle("q") == ("", True)


def test_a_mount_that_is_not_live_is_a_rotator_that_does_not_answer(caplog):
    link = FakeLink()
    proto = RotctlProtocol(link, allow_commands=False)
    link.why = "the mount left the bus (its liveliness token is gone)"
    assert proto.handle("p") == ("RPRT -5\n", False)
    assert proto.handle("+p")[0].endswith("RPRT -5\n")
    info = proto.handle("_")[0]
    assert "not live: the mount left the bus" in info
    assert "1\n2\n" in proto.handle("\\dump_state")[0]  # the limits still: a client asks them to connect
    assert caplog.text.count("the mount left the bus") >= 2  # get_info and dump_state said why in the log


def test_the_bus_link_fails_p_once_the_mount_is_gone_or_silent(memory, caplog):
    """Before, `p` answered the last position with RPRT 0 after the mount (or the whole stack) was gone."""
    memory.service("sim")
    memory.service("mount")
    now = [100.0]
    link = BusMountLink(memory.bus("rotctld"), clock=lambda: now[0])
    try:
        proto = RotctlProtocol(link, allow_commands=False)
        az, el = (float(v) for v in proto.handle("p")[0].split())
        assert link.problem() is None
        # Telemetry older than FRESH_S: the mount is asked, answers, and `p` goes on.
        now[0] += 10.0
        assert proto.handle("p")[0].count("\n") == 2
        # The mount goes: its token goes with it, and `p` fails at once, saying why in the log.
        memory.stop("mount")
        wait_until(lambda: link.problem() is not None, 5, "the mount's token going")
        assert proto.handle("p") == ("RPRT -5\n", False)
        assert "the mount left the bus" in caplog.text
    finally:
        link.close()


def test_the_bus_link_fails_p_when_the_mount_does_not_answer(memory):
    """A mount whose token is still there (a hung process, within its lease) but which answers nothing."""
    memory.service("sim")
    memory.service("mount")
    now = [100.0]
    link = BusMountLink(memory.bus("rotctld"), clock=lambda: now[0])
    try:
        assert link.position() is not None
        link.ASK_TIMEOUT_S = 0.2
        wait_until(lambda: link._mounts, 5, "the mount's token")
        # A token that stays while nothing answers: a hung mount, within its lease.
        from shared.protocol.keys import Keys

        hung = memory.transport().declare_token(Keys(SITE).alive("mount", "hung"))
        wait_until(lambda: "hung" in link._mounts, 5, "the hung mount's token")
        memory.stop("mount")
        wait_until(lambda: link._mounts == {"hung"}, 5, "the stopped mount's token going")
        assert link.position() is not None  # its last telemetry is fresh: within FRESH_S it is taken
        now[0] += link.FRESH_S + 0.1
        assert link.position() is None and "does not answer" in link.problem()
        hung.undeclare()
    finally:
        link.close()


def test_bad_lines_get_hamlib_errors_and_send_nothing():
    link = FakeLink()
    proto = RotctlProtocol(link, allow_commands=True)
    for line in ("P 10", "P ten 20", "P nan 20", "P 1 2 3", "p 5"):
        assert proto.handle(line)[0] == "RPRT -1\n", line
    assert proto.handle("Z")[0] == "RPRT -4\n"  # not implemented
    assert link.sent == []
    link.refuse = "elevation 5.000 deg is below the limit 10.0 deg"
    assert proto.handle("P 10 5")[0] == "RPRT -9\n"  # the mount's refusal


def test_a_read_only_server_refuses_every_command():
    link = FakeLink()
    proto = RotctlProtocol(link, allow_commands=False)
    for line in ("P 10 20", "S", "K", "+P 10 20"):
        assert proto.handle(line)[0].endswith("RPRT -9\n"), line
    assert link.sent == []
    assert proto.handle("p")[0] == "123.46\n45.50\n"


@pytest.fixture
def served_mount(memory, tmp_path):
    """The real mount service (sim driver, Az/El geometry) on the memory bus, behind the server on TCP."""
    path = scenario_file(tmp_path, mount={"geometry": "azel", "stow_az_deg": 180.0, "stow_el_deg": 60.0})
    memory.service("sim", "--scenario", str(path), "--config", str(path))
    memory.service("mount", "--config", str(path))
    bus = memory.bus("rotctld")
    link = BusMountLink(bus)
    servers = []

    def start(allow: bool) -> int:
        server = serve("127.0.0.1", 0, lambda: RotctlProtocol(link, allow))
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return server.server_address[1]

    yield start, memory
    for s in servers:
        s.shutdown()
        s.server_close()
    link.close()


def rotctl(port: int, *cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(["rotctl", "-m", "2", "-r", f"127.0.0.1:{port}", *cmd], capture_output=True, text=True,
                          timeout=30)


def _mount_state(memory):
    from services.bus import Bus

    bus = memory.bus("check")
    return bus.request(bus.keys.state("mount"), timeout=5.0).state


@pytest.mark.hamlib
def test_rotctl_reads_and_sets_the_mount_through_the_server(served_mount):
    start, memory = served_mount
    port = start(True)
    out = rotctl(port, "p")
    assert out.returncode == 0, out.stderr
    az, el = (float(v) for v in out.stdout.split())
    st = _mount_state(memory)
    assert (az, el) == pytest.approx((st["measured_az_deg"], st["measured_el_deg"]), abs=0.01)
    # A goto through the mount's own checks: the mount goes there.
    out = rotctl(port, "P", "150", "40")
    assert out.returncode == 0 and "error" not in out.stdout.lower(), out.stdout + out.stderr
    wait_until(lambda: _mount_state(memory)["state"] == "IDLE" and _mount_state(memory)["arrived"], 30, "arrival")
    st = _mount_state(memory)
    assert (st["measured_az_deg"], st["measured_el_deg"]) == pytest.approx((150.0, 40.0), abs=0.05)
    az, el = (float(v) for v in rotctl(port, "p").stdout.split())
    assert (az, el) == pytest.approx((150.0, 40.0), abs=0.05)
    # Below the site's elevation limit: Hamlib's client refuses it from the limits the server gave.
    rotctl(port, "P", "150", "5")
    assert _mount_state(memory)["measured_el_deg"] == pytest.approx(40.0, abs=0.05)


@pytest.mark.hamlib
def test_a_read_only_server_lets_rotctl_read_but_not_move(served_mount):
    start, memory = served_mount
    port = start(False)
    before = _mount_state(memory)
    assert rotctl(port, "p").returncode == 0
    rotctl(port, "P", "150", "40")
    after = _mount_state(memory)
    assert after["cmd_id"] == before["cmd_id"] and after["measured_az_deg"] == before["measured_az_deg"]


@pytest.mark.process
def test_the_cli_without_a_router_says_so_in_one_line():
    import sys

    from conftest import ROOT
    from services.launcher import free_port

    port = free_port()
    p = subprocess.run([sys.executable, "-m", "beamlock", "rotctld", "--connect", f"tcp/127.0.0.1:{port}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip() == f"beamlock rotctld: no router at tcp/127.0.0.1:{port}; start a stack with " \
                               "`beamlock up` or give --connect"
