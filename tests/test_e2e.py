"""End to end: the stack as real processes, driven by the `beamlock` CLI."""

from __future__ import annotations

import json
import re
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from conftest import ROOT, SITE, scenario_file, wait_until
from agent_svc.recorder import read_session
from services.launcher import STACK, free_port, port_open

pytestmark = pytest.mark.e2e

FIGURES = ("mae_deg", "max_deg", "rms_deg", "sd_deg", "mean_snr_db", "efficiency", "loss_db", "steps", "sim_s",
           "wall_s", "policy", "scenario", "seed")


def beamlock(*args, env=None, timeout=240, check=True) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "beamlock", *args]
    p = subprocess.run(cmd, cwd=ROOT, env=env or os.environ.copy(), capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}")
    return p


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    return scenario_file(tmp, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})


def _env_without_stack(tmp_path):
    # Point the CLI at a port where nothing listens, so `track` starts its own stack.
    return dict(os.environ, BEAMLOCK_CONNECT=f"tcp/127.0.0.1:{free_port()}", BEAMLOCK_SITE=SITE)


def test_track_starts_a_stack_runs_the_session_and_is_deterministic(short_scenario, tmp_path):
    env = _env_without_stack(tmp_path)
    runs = []
    for seed in (3, 3, 4):
        p = beamlock("track", "--scenario", str(short_scenario), "--policy", "fit", "--seed", str(seed), "--json",
                     "--log-dir", str(tmp_path / "logs"), env=env)
        runs.append(json.loads(p.stdout))
    a, b, c = runs
    for key in FIGURES:
        assert key in a, key
    assert a["phase"] == "DONE" and a["policy"] == "fit" and a["seed"] == 3
    assert a["steps"] > 60 and a["sim_s"] >= 1800  # ~10 min of the half hour go to the slew from stow
    assert a["mae_deg"] < 0.03 and a["mean_snr_db"] > 25
    assert a["efficiency"] == pytest.approx(0.625, abs=0.01)  # the paper's scan at the half-power circle
    same = {k: a[k] for k in ("mae_deg", "max_deg", "rms_deg", "sd_deg", "mean_snr_db", "steps", "sim_s")}
    assert same == {k: b[k] for k in same}, "the same seed must give the same figures"
    assert same != {k: c[k] for k in same}, "another seed should give other figures"
    # The session record: header, every step with commanded/measured/estimate/truth/SNR/phase, summary.
    header, steps, summary = read_session(a["record"])
    assert header["policy"] == "fit" and header["seed"] == 3
    assert len(steps) == a["steps"] and summary["mae_deg"] == a["mae_deg"]
    for field in ("aim_cmd_x_deg", "aim_x_deg", "est_x_deg", "true_x_deg", "error_deg", "aim_snr_db", "phase",
                  "scan_snr_db"):
        assert steps[-1][field] is not None, field
    # Nothing is left running.
    out = subprocess.run(["pgrep", "-f", str(tmp_path / "logs")], capture_output=True, text=True)
    assert out.stdout.strip() == ""


def test_program_with_a_pointing_model_error_is_off_by_that_error(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:20:00+07:00"},
                         sim={"pointing_model_x_deg": 0.5})
    env = _env_without_stack(tmp_path)
    prog = json.loads(beamlock("track", "--scenario", str(path), "--policy", "program", "--json", env=env).stdout)
    fit = json.loads(beamlock("track", "--scenario", str(path), "--policy", "fit", "--json", env=env).stdout)
    assert prog["mae_deg"] == pytest.approx(0.5, abs=0.02)
    assert fit["mae_deg"] < 0.1 and fit["mean_snr_db"] > prog["mean_snr_db"]


@pytest.fixture
def up(tmp_path, short_scenario):
    port = free_port()
    env = dict(os.environ, BEAMLOCK_SITE=SITE)
    log = (tmp_path / "up.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "beamlock", "up", "--no-track", "--port", str(port),
                             "--scenario", str(short_scenario), "--log-dir", str(tmp_path / "logs"), "--viewer-port", "0"],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    endpoint = f"tcp/127.0.0.1:{port}"
    wait_until(lambda: port_open("127.0.0.1", port), 30, "the launcher's router")
    yield proc, endpoint, env, tmp_path
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    log.close()


def _status(endpoint, env):
    p = beamlock("status", "--connect", endpoint, "--site", SITE, "--json", env=env, check=False)
    return json.loads(p.stdout) if p.returncode == 0 else []


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(x) for x in out]


def test_up_status_echo_restart_and_clean_stop(up, short_scenario):
    proc, endpoint, env, tmp_path = up
    rows = wait_until(lambda: (r := _status(endpoint, env)) and len({x["service"] for x in r}) >= len(STACK) and r, 40,
                      f"{len(STACK)} live services")
    assert {r["service"] for r in rows} >= set(STACK)
    assert all(r["pid"] != "?" and r["host"] for r in rows)
    assert beamlock("status", "--connect", endpoint, "--site", SITE, "--service", "mount", env=env).returncode == 0
    missing = beamlock("status", "--connect", endpoint, "--site", "elsewhere", "--service", "mount", env=env,
                       check=False)
    assert missing.returncode == 1 and "no beamlock services alive on site elsewhere" in missing.stdout
    # `up` prints the page's address, and the page answers there.
    url = wait_until(lambda: re.search(r"viewer on (http://127\.0\.0\.1:\d+/)", (tmp_path / "up.log").read_text()),
                     30, "the viewer's address").group(1)
    assert "<html" in urllib.request.urlopen(url, timeout=10).read(2000).decode(errors="replace").lower()
    # The logs are the stack's own folder (named by its port, printed by up); viser's banner is not in them.
    folder = tmp_path / "logs" / f"stack-{endpoint.rsplit(':', 1)[1]}"
    assert f"logs in {folder}/" in (tmp_path / "up.log").read_text()
    viewer_log = (folder / "viewer.log").read_text()
    assert "viewer on http://" in viewer_log and "Websocket" not in viewer_log and "\u256d" not in viewer_log

    # echo shows live, decoded messages while a session runs.
    echo = subprocess.Popen([sys.executable, "-m", "beamlock", "echo", f"beamlock/{SITE}/**", "--connect", endpoint,
                             "--count", "20"], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    # ...and stops quietly when its reader goes away (`| head`), with no traceback per sample.
    piped = subprocess.Popen(["sh", "-c", f"'{sys.executable}' -m beamlock echo 'beamlock/{SITE}/**' --connect {endpoint} "
                              f"2>'{tmp_path / 'echo.err'}' | head -n 3 >'{tmp_path / 'echo.out'}'"], cwd=ROOT, env=env)
    track = beamlock("track", "--scenario", str(short_scenario), "--policy", "steptrack", "--connect", endpoint,
                     "--json", "--quiet", env=env)
    assert piped.wait(30) == 0
    assert len((tmp_path / "echo.out").read_text().splitlines()) == 3
    assert "Traceback" not in (tmp_path / "echo.err").read_text() and "BrokenPipe" not in (tmp_path / "echo.err").read_text()
    assert json.loads(track.stdout)["phase"] == "DONE"
    lines = [json.loads(x) for x in echo.communicate(timeout=30)[0].splitlines()]
    assert len(lines) == 20
    assert {"key", "type", "t", "src", "seq", "body"} <= set(lines[0])
    assert any(x["type"] in ("mount.state", "sdr.snr", "agent.step", "agent.status") for x in lines)

    # A scenario the running stack was not configured for is refused, with the reason.
    other = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:10:00+07:00"},
                          site={"elevation_limit_deg": 5.0})
    refused = beamlock("track", "--scenario", str(other), "--policy", "fit", "--connect", endpoint, "--quiet",
                       env=env, check=False)
    assert refused.returncode == 2 and "elevation_limit_deg" in refused.stderr and "configured differently" in refused.stderr

    # A crashed service is restarted by the launcher.
    mount_pid = next(int(r["pid"]) for r in rows if r["service"] == "mount")
    os.kill(mount_pid, signal.SIGKILL)
    wait_until(lambda: any(r["service"] == "mount" and int(r["pid"]) != mount_pid for r in _status(endpoint, env)),
               40, "a restarted mount service")

    # Ctrl-C stops everything: the launcher exits and leaves no children behind.
    children = _children(proc.pid)
    assert len(children) == 8  # router + seven services
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 0
    for pid in children:
        wait_until(lambda: not os.path.exists(f"/proc/{pid}") or "zombie" in open(f"/proc/{pid}/status").read().lower(),
                   10, f"child {pid} to exit")


def test_killed_launcher_leaves_no_orphans(up):
    proc, endpoint, env, tmp_path = up
    wait_until(lambda: len(_children(proc.pid)) == 8, 30, "eight children")
    children = _children(proc.pid)
    proc.kill()
    proc.wait()
    for pid in children:
        wait_until(lambda: not os.path.exists(f"/proc/{pid}"), 15, f"orphan {pid} to exit")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_up_started_with_sigint_ignored_stops_cleanly(tmp_path, short_scenario, sig):
    """As `beamlock up &` in a script (or a CI runner) starts it: SIGINT ignored on entry.  up sets
    its own handlers, so either signal stops the whole tree within 10 s and leaves no process."""
    port = free_port()
    log = (tmp_path / "up.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "beamlock", "up", "--no-track", "--port", str(port),
                             "--scenario", str(short_scenario), "--log-dir", str(tmp_path / "logs"), "--viewer-port", "0"],
                            cwd=ROOT, env=dict(os.environ, BEAMLOCK_SITE=SITE), stdout=log, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_until(lambda: "stack is up" in (tmp_path / "up.log").read_text(), 60, "the stack to come up")
        children = _children(proc.pid)
        assert len(children) == 8
        t0 = time.monotonic()
        proc.send_signal(sig)
        assert proc.wait(10) == 0, (tmp_path / "up.log").read_text()
        assert "beamlock: stopping" in (tmp_path / "up.log").read_text()
        for pid in children:
            wait_until(lambda: not os.path.exists(f"/proc/{pid}"), 10 - (time.monotonic() - t0), f"child {pid} to exit")
        assert time.monotonic() - t0 < 10
        assert "restart" not in (tmp_path / "up.log").read_text()  # nothing was restarted on the way down
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()


@pytest.mark.parametrize("name", ["leo-xy", "leo-azel"])
def test_a_satellite_pass_on_program_track_through_the_stack_is_what_it_is_in_process(tmp_path, name):
    # A pass: every dwell's ephemeris asked of the ephemeris service; on the Az/El rotator (servo
    # timing) each move's lead learnt from the dwells' times as they come over the bus.
    from beamlock.inprocess import run_inprocess
    from shared.scenario import load_scenario

    path = ROOT / "scenarios" / f"{name}.toml"
    env = _env_without_stack(tmp_path)
    stack = json.loads(beamlock("track", "--scenario", str(path), "--policy", "conscan", "--json",
                                "--log-dir", str(tmp_path / "logs"), env=env).stdout)
    local = run_inprocess(load_scenario(path), "conscan", 1)
    assert stack["phase"] == local["phase"] == "DONE" and stack["steps"] == local["steps"] >= 20
    for key in ("mae_deg", "max_deg", "efficiency", "mean_snr_db"):
        assert stack[key] == pytest.approx(local[key], abs=1e-9), key


def test_two_stacks_from_one_checkout_log_to_their_own_folders(tmp_path):
    """Before, two stacks wrote the same .beamlock/logs/*.log, interleaved."""
    from services.launcher import Supervisor

    sups = [Supervisor(endpoint=f"tcp/127.0.0.1:{free_port()}", site=SITE, services=("ephemeris",),
                       log_dir=tmp_path / "logs") for _ in range(2)]
    try:
        for s in sups:
            s.start()
        for s in sups:
            wait_until(lambda s=s: (s.folder / "ephemeris.log").is_file() and (s.folder / "router.log").is_file(), 30,
                       "the stack's logs")
        assert sups[0].folder != sups[1].folder and sups[0].folder.parent == sups[1].folder.parent == tmp_path / "logs"
        assert {c.log_path.parent for c in sups[0].children} == {sups[0].folder}
        assert {c.log_path.parent for c in sups[1].children} == {sups[1].folder}
    finally:
        for s in sups:
            s.stop()
