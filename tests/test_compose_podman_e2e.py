"""compose.yaml, run for real: the project's image built with podman (no registry: its base from
Debian's packages, deploy/podman/base-image.sh), every service of `--profile all` up with
podman-compose (the router from the project's image, deploy/compose.local-router.yaml) on private
ports, each healthy, a whole paper-m33 session through `exec agent beamlock track` equal to the
in-process run, a killed service brought back by its restart policy, and `down -v` leaving nothing.

podman's storage (images, containers) is under tmp_path (CONTAINERS_STORAGE_CONF), so the test builds
the base and the image each run (about 2.5 min on 2 cores) and writes nothing outside tmp_path.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from services.launcher import free_port

pytestmark = pytest.mark.e2e

IMAGE = "localhost/beamlock:test"
BASE = "localhost/beamlock-base:bookworm"
SERVICES = ("sim", "mount", "sdr", "ephemeris", "agent", "trainer", "study", "worker", "viewer")
HEALTHY_WITHIN_S = 120.0


def _missing() -> str:
    for tool in ("podman", "runc", "debootstrap"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (make test installs Debian's podman, runc and debootstrap)"
    if shutil.which("podman-compose", path=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"]) is None:
        return "podman-compose is not installed (pyproject.toml's test extra has it)"
    if os.geteuid() != 0:
        return "podman here runs as root (debootstrap and the sandbox's rootless limits)"
    return ""


@pytest.fixture(scope="module")
def podman(tmp_path_factory):
    why = _missing()
    if why:
        pytest.skip(why)
    d = tmp_path_factory.mktemp("podman")
    (d / "storage.conf").write_text(f'[storage]\ndriver = "overlay"\ngraphroot = "{d}/graph"\nrunroot = "{d}/run"\n')
    env = dict(os.environ, CONTAINERS_CONF=str(ROOT / "deploy" / "podman" / "containers.conf"),
               CONTAINERS_STORAGE_CONF=str(d / "storage.conf"), BEAMLOCK_BASE_IMAGE=BASE,
               PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"])
    t0 = time.monotonic()
    build = subprocess.run([str(ROOT / "deploy" / "podman" / "build-image.sh"), IMAGE], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    print(f"\nimage built in {time.monotonic() - t0:.0f} s")  # shown with -s
    return env


def _run(env, *argv, timeout=120, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run(list(argv), cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, (argv, r.stdout[-2000:], r.stderr[-2000:])
    return r


def _healthy(env, container: str) -> bool:
    return _run(env, "podman", "healthcheck", "run", container, check=False).returncode == 0


def _wait_healthy(env, containers, within_s: float = HEALTHY_WITHIN_S) -> None:
    """podman schedules no health checks without systemd: they are run here, until each passes."""
    deadline = time.monotonic() + within_s
    left = list(containers)
    while left and time.monotonic() < deadline:
        left = [c for c in left if not _healthy(env, c)]
        if left:
            time.sleep(1.0)
    assert not left, f"not healthy within {within_s:g} s: {left}"


def test_compose_runs_every_service_and_a_session_is_the_in_process_one(podman, tmp_path):
    from beamlock.inprocess import run_inprocess
    from shared.scenario import load_scenario

    project = f"bltest{free_port()}"
    env = dict(podman, BEAMLOCK_IMAGE=IMAGE, BEAMLOCK_ROUTER_PORT=str(free_port()),
               BEAMLOCK_VIEWER_PORT=str(free_port()), BEAMLOCK_STUDY_PORT=str(free_port()))
    compose = ["podman-compose", "-p", project, "-f", "compose.yaml", "-f", "deploy/compose.local-router.yaml",
               "--profile", "all"]
    names = {s: f"{project}_{s}_1" for s in SERVICES}
    try:
        t0 = time.monotonic()
        _run(env, *compose, "up", "-d", timeout=300)
        _wait_healthy(env, names.values())
        up_s = time.monotonic() - t0

        # A whole session through the stack in the containers: the in-process figures, to 1e-9 deg.
        t0 = time.monotonic()
        r = _run(env, "podman", "exec", names["agent"], "beamlock", "track", "--scenario", "scenarios/paper-m33.toml",
                 "--policy", "fit", "--json", "--quiet", timeout=300)
        track_s = time.monotonic() - t0
        remote = json.loads(r.stdout)
        local = run_inprocess(load_scenario(ROOT / "scenarios" / "paper-m33.toml"), "fit", 1)
        assert remote["phase"] == "DONE" and remote["steps"] == local["steps"] > 400
        for k in ("mae_deg", "max_deg", "rms_deg", "efficiency"):
            assert abs(remote[k] - local[k]) < 1e-9, (k, remote[k], local[k])

        # A service whose process dies (not `podman kill`, which podman counts as a person's stop) comes
        # back under compose.yaml's `restart: unless-stopped`, and is healthy again.
        pid = _run(env, "podman", "inspect", names["mount"], "--format", "{{.State.Pid}}").stdout.strip()
        child = subprocess.run(["pgrep", "-P", pid], capture_output=True, text=True).stdout.split()[0]
        os.kill(int(child), 9)
        restarted = lambda: _run(env, "podman", "inspect", names["mount"], "--format",  # noqa: E731
                                 "{{.RestartCount}} {{.State.Status}}").stdout.split() == ["1", "running"]
        deadline = time.monotonic() + 30
        while not restarted() and time.monotonic() < deadline:
            time.sleep(0.5)
        assert restarted(), _run(env, "podman", "ps", "-a").stdout
        _wait_healthy(env, [names["mount"]], 60)
        print(f"\nup and healthy in {up_s:.0f} s; paper-m33 through the containers in {track_s:.1f} s")
    finally:
        down = _run(env, *compose, "down", "-v", timeout=180, check=False)
    assert down.returncode == 0, down.stderr[-2000:]
    # Nothing left behind: containers, the project's network, its volumes.
    assert not _run(env, "podman", "ps", "-a", "-q", "--filter", f"label=io.podman.compose.project={project}").stdout.strip()
    assert project not in _run(env, "podman", "network", "ls", "--format", "{{.Name}}").stdout
    assert project not in _run(env, "podman", "volume", "ls", "--format", "{{.Name}}").stdout
