"""Across machines, under test: network namespaces joined by veth links to a router's namespace
(iproute2, as root), the router, the dish (simulator and mount), the receiver (SDR) and the
control PC (ephemeris, agent, and the CLI following the session) each in its own namespace, as
separate processes.  Mid-session the control PC's link is cut for 5 s: the mount's watchdog stops
the dish and it holds position while its commander is unreachable; the link comes back, the
session takes up again by itself and completes, and no recorded step is lost."""

from __future__ import annotations

import datetime
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid

import pytest

from agent_svc.recorder import read_session
from conftest import SITE, scenario_file, wait_until

pytestmark = pytest.mark.e2e
SUBNET = "10.251.77"  # only inside the namespaces this test makes (no route leaves them)
PORT = 7447
CUT_S = 5.0

OBSERVER = r'''
import json, sys, time
from services.bus import Bus
from services.transport import ZenohTransport
from services.runtime import open_session
from shared.protocol.keys import Keys
keys = Keys(sys.argv[2])
bus = Bus(ZenohTransport(open_session(mode="client", connect=[sys.argv[1]])), keys, "cli", "netns-observer")
while True:
    row = {"wall": time.time()}
    for svc in ("sim", "mount"):
        try:
            row[svc] = bus.request(keys.state(svc), timeout=1.0).state
        except Exception as exc:
            row[svc] = {"error": str(exc)}
    print(json.dumps({"wall": row["wall"], "moves": row["sim"].get("moves"), "mount": row["mount"].get("state"),
                      "reason": row["mount"].get("reason")}), flush=True)
    time.sleep(0.2)
'''


def mount_log_events(procs, name: str) -> list[tuple[float, str]]:
    """(wall time, line) of a service's log lines (logging's asctime: local time, milliseconds)."""
    proc = next(p for p in procs if p.name == name)
    out = []
    for line in proc.output().splitlines():
        try:
            stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
        except ValueError:
            continue
        out.append((stamp.timestamp(), line))
    return out


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def net():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.fail("this test needs root and iproute2 (both are there here and in CI)")
    tag = uuid.uuid4().hex[:5]
    hosts = {"dish": 2, "rx": 3, "ctl": 4, "obs": 5}
    ns = {h: f"bl{tag}-{h}" for h in (*hosts, "router")}
    made: list[str] = []
    try:
        for name in ns.values():
            ip("netns", "add", name)
            made.append(name)
            ip("-n", name, "link", "set", "lo", "up")
        r = ns["router"]
        ip("-n", r, "link", "add", "br0", "type", "bridge")
        ip("-n", r, "addr", "add", f"{SUBNET}.1/24", "dev", "br0")
        ip("-n", r, "link", "set", "br0", "up")
        for host, n in hosts.items():
            # veth pairs are made in the router's namespace, then one end moves to the host's.
            ip("-n", r, "link", "add", f"h{host}", "type", "veth", "peer", "name", f"p{host}")
            ip("-n", r, "link", "set", f"h{host}", "netns", ns[host])
            ip("-n", r, "link", "set", f"p{host}", "master", "br0")
            ip("-n", r, "link", "set", f"p{host}", "up")
            ip("-n", ns[host], "addr", "add", f"{SUBNET}.{n}/24", "dev", f"h{host}")
            ip("-n", ns[host], "link", "set", f"h{host}", "up")
        yield ns
    finally:
        for name in made:
            subprocess.run(["ip", "netns", "pids", name], capture_output=True)
            for pid in subprocess.run(["ip", "netns", "pids", name], capture_output=True, text=True).stdout.split():
                try:
                    os.kill(int(pid), 9)
                except ProcessLookupError:
                    pass
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


def test_a_cut_link_stops_the_dish_and_the_session_recovers_by_itself(net, bench, tmp_path):
    endpoint = f"tcp/{SUBNET}.1:{PORT}"
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T00:00:00+07:00"})
    sessions = tmp_path / "sessions"

    def run_in(host: str, name: str, *argv: str):
        return bench.spawn(name, ["ip", "netns", "exec", net[host], sys.executable, *argv])

    router = run_in("router", "router", "-m", "services.router", "--listen", endpoint)
    common = ["--connect", endpoint, "--site", SITE, "--config", str(path)]
    run_in("dish", "sim", "-m", "sim_svc", *common, "--scenario", str(path), "--speed", "0")
    run_in("dish", "mount", "-m", "mount_svc", *common)
    run_in("rx", "sdr", "-m", "sdr_svc", *common)
    run_in("ctl", "ephemeris", "-m", "ephemeris_svc", *common)
    agent = run_in("ctl", "agent", "-m", "agent_svc", *common, "--sessions", str(sessions))
    observer_py = tmp_path / "observer.py"
    observer_py.write_text(OBSERVER)
    observer = run_in("obs", "observer", str(observer_py), endpoint, SITE)
    wait_until(lambda: '"mount": "' in observer.output() and '"moves": ' in observer.output()
               and "error" not in observer.output().splitlines()[-1], 60, "the stack across the namespaces")
    track = run_in("ctl", "track", "-m", "beamlock", "track", "--connect", endpoint, "--scenario", str(path),
                   "--policy", "fit", "--seed", "2", "--json", "--quiet")
    record = wait_until(lambda: next(iter(sessions.glob("*.jsonl")), None), 60, "the session's record")
    wait_until(lambda: len(read_session(record)[1]) >= 5, 60, "five recorded steps")

    cut_at = time.time()
    ip("-n", net["router"], "link", "set", "pctl", "down")
    time.sleep(CUT_S)  # the cut itself: nothing to wait for but the clock
    ip("-n", net["router"], "link", "set", "pctl", "up")
    restored_at = time.time()

    try:
        track.popen.wait(60)
    except subprocess.TimeoutExpired:  # a hang: have the agent and the client write their stacks, then fail
        for proc in (agent, track):
            for pid in [proc.pid, *map(int, subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                                           text=True).stdout.split())]:
                os.kill(pid, signal.SIGUSR1)
        time.sleep(1.0)
        others = "".join(f"{p.name}:\n{p.output()[-6000:]}\n" for p in bench.procs if p.name in ("mount", "sim"))
        raise AssertionError(f"the session hung after the cut:\nagent:\n{agent.output()[-20000:]}\n"
                             f"track:\n{track.output()[-20000:]}\n{others}"
                             f"observer:\n{observer.output()[-4000:]}") from None
    assert track.popen.returncode == 0, track.output()
    summary = json.loads(track.output().strip().splitlines()[-1])
    assert summary["phase"] == "DONE", summary
    header, steps, recorded = read_session(record)
    assert len(steps) == summary["steps"] and [s["step"] for s in steps] == list(range(len(steps)))
    # A step is lost only if a request of it failed; the cut may fall in a dwell that merely waited.
    assert recorded["steps_lost"] == len(recorded["outages"]) <= 2, recorded

    # The mount's own log says when it halted and when it took a commander again: every motion
    # needs a tracking goto, so none started while the agent was unreachable.
    events = mount_log_events(bench.procs, "mount")
    halts = [(t, line) for t, line in events if "mount halting: watchdog" in line and cut_at < t < restored_at]
    assert halts, f"the mount was not halted by its watchdog during the cut:\n{events}"
    halted_at, why = halts[0]
    resumed = [t for t, line in events if "mount tracking for agent/" in line and t > halted_at]
    assert resumed and resumed[0] > restored_at, f"the dish was taken up again while the link was cut:\n{events}"
    rows = [json.loads(x) for x in observer.output().splitlines() if x.startswith("{")]
    seen = {r["moves"] for r in rows if halted_at < r["wall"] < restored_at and r["moves"] is not None}
    assert len(seen) <= 1, f"the dish moved while its commander was unreachable: {sorted(seen)}"
    print(f"\nlink cut {CUT_S:g} s: halted {halted_at - cut_at:.1f} s after the cut ({why.split('halting: ')[1]}); "
          f"tracking again {resumed[0] - restored_at:.1f} s after the link came back; steps lost "
          f"{recorded['steps_lost']}; outages {recorded['outages']}; recorded {len(steps)} of {summary['steps']}")
    router.stop()
