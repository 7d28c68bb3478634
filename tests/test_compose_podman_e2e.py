"""compose.yaml, run for real: the project's image built with podman (no registry: its base from
Debian's packages, deploy/podman/base-image.sh), every service of `--profile all` up with
podman-compose (the router from the project's image, deploy/compose.local-router.yaml) on private
ports, each healthy, a whole paper-m33 session through `exec agent beamlock track` equal to the
in-process run, a killed service brought back by its restart policy, and `down -v` leaving nothing;
then the secured deployment as two "hosts": the control, receiver and sim roles as one compose
project with deploy/compose.secure.yaml (a login per service), the dish role as a second project that
reaches the first one's router through its published port, and the operator's session from outside.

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


class Project:
    """One podman-compose project (a "host"): its files, profiles and environment; `down -v` checked
    to leave none of its containers, networks or volumes."""

    def __init__(self, env: dict, name: str, files: tuple[str, ...], profiles: tuple[str, ...], up_args=()):
        self.env, self.name, self.up_args = env, name, tuple(up_args)
        self.argv = ["podman-compose", "-p", name, *(a for f in files for a in ("-f", f)),
                     *(a for p in profiles for a in ("--profile", p))]

    def container(self, service: str) -> str:
        return f"{self.name}_{service}_1"

    def up(self) -> None:
        _run(self.env, *self.argv, "up", "-d", *self.up_args, timeout=300)

    def down(self) -> None:
        down = _run(self.env, *self.argv, "down", "-v", timeout=180, check=False)
        assert down.returncode == 0, down.stderr[-2000:]
        label = f"label=io.podman.compose.project={self.name}"
        assert not _run(self.env, "podman", "ps", "-a", "-q", "--filter", label).stdout.strip()
        assert self.name not in _run(self.env, "podman", "network", "ls", "--format", "{{.Name}}").stdout
        assert self.name not in _run(self.env, "podman", "volume", "ls", "--format", "{{.Name}}").stdout


def _same_as_in_process(remote: dict) -> None:
    from beamlock.inprocess import run_inprocess
    from shared.scenario import load_scenario

    local = run_inprocess(load_scenario(ROOT / "scenarios" / "paper-m33.toml"), "fit", 1)
    assert remote["phase"] == "DONE" and remote["steps"] == local["steps"] > 400
    for k in ("mae_deg", "max_deg", "rms_deg", "efficiency"):
        assert abs(remote[k] - local[k]) < 1e-9, (k, remote[k], local[k])


TRACK = ("beamlock", "track", "--scenario", "scenarios/paper-m33.toml", "--policy", "fit", "--json", "--quiet")


def test_compose_runs_every_service_and_a_session_is_the_in_process_one(podman):
    env = dict(podman, BEAMLOCK_IMAGE=IMAGE, BEAMLOCK_ROUTER_PORT=str(free_port()),
               BEAMLOCK_VIEWER_PORT=str(free_port()), BEAMLOCK_STUDY_PORT=str(free_port()))
    stack = Project(env, f"bltest{free_port()}", ("compose.yaml", "deploy/compose.local-router.yaml"), ("all",))
    names = {s: stack.container(s) for s in SERVICES}
    try:
        t0 = time.monotonic()
        stack.up()
        _wait_healthy(env, names.values())
        up_s = time.monotonic() - t0

        # A whole session through the stack in the containers: the in-process figures, to 1e-9 deg.
        t0 = time.monotonic()
        r = _run(env, "podman", "exec", names["agent"], *TRACK, timeout=300)
        track_s = time.monotonic() - t0
        _same_as_in_process(json.loads(r.stdout))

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
        stack.down()


def test_secured_compose_on_two_hosts_with_a_login_per_service(podman, tmp_path):
    """The control host (router, agent, ephemeris, trainer, study, viewer) with the receiver and the
    simulator, and the dish host as a second project: its mount reaches the router through the port
    the first project publishes, as from another machine.  Each service logs in as itself; the
    operator starts the session from outside the containers."""
    port = free_port()
    certs = tmp_path / "certs"  # no TLS here; the override mounts the folder all the same (not ./deploy/certs)
    certs.mkdir()
    env = dict(podman, BEAMLOCK_IMAGE=IMAGE, BEAMLOCK_ROUTER_PORT=str(port), BEAMLOCK_VIEWER_PORT=str(free_port()),
               BEAMLOCK_STUDY_PORT=str(free_port()), BEAMLOCK_CERTS=str(certs))
    files = ("compose.yaml", "deploy/compose.secure.yaml", "deploy/compose.local-router.yaml")
    control = Project(env, f"blctl{port}", files, ("control", "receiver", "sim"))
    # podman's name for the host that publishes the port; on another machine, the control host's address.
    # --no-deps: podman-compose 1.6 ignores `required: false` and would wait for a router it does not run.
    dish = Project(dict(env, BEAMLOCK_ROUTER=f"tcp/host.containers.internal:{port}"), f"bldish{port}", files,
                   ("dish",), up_args=("--no-deps",))
    outside = {k: v for k, v in env.items() if not k.startswith("BEAMLOCK_")}
    try:
        control.up()
        dish.up()
        _wait_healthy(env, [*(control.container(s) for s in ("sim", "sdr", "ephemeris", "agent", "trainer", "study",
                                                             "viewer")), dish.container("mount")])
        endpoint = f"tcp/127.0.0.1:{port}"
        anonymous = _run(outside, sys.executable, "-m", "beamlock", "status", "--connect", endpoint, check=False)
        assert anonymous.returncode != 0 and "refused the session" in anonymous.stderr, anonymous

        def login(user: str) -> dict:
            return dict(outside, BEAMLOCK_USER=user,
                        BEAMLOCK_PASSWORD_FILE=str(ROOT / "deploy" / "secrets.example" / f"{user}.password"))

        viewer = _run(login("viewer"), sys.executable, "-m", *TRACK, "--connect", endpoint, check=False)
        assert viewer.returncode != 0 and "'viewer' may not send it (operator may" in viewer.stderr, viewer
        r = _run(login("operator"), sys.executable, "-m", *TRACK, "--connect", endpoint, timeout=300)
        _same_as_in_process(json.loads(r.stdout))
    finally:
        try:
            dish.down()
        finally:
            control.down()
