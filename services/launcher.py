"""The local launcher: an embedded router and every service as its own child process,
supervised (a crashed child is restarted), stopped cleanly, never orphaned."""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.zenoh_conf import DEFAULT_ENDPOINT, port_open  # noqa: F401 (port_open: the launcher's probe, also the CLI's)
from shared.config import DEFAULT_SITE
from shared.paths import logs_dir

STACK = ("sim", "mount", "sdr", "ephemeris", "agent", "trainer", "viewer")
TRACKING = ("sim", "mount", "sdr", "ephemeris", "agent")  # what a session needs; the trainer is optional
HEADLESS = tuple(s for s in STACK if s != "viewer")  # stacks started for one run (track, bench): no page
MAX_RESTARTS = 5


def _die_with_parent() -> None:
    """Child-side: receive SIGTERM when the launcher dies, even by SIGKILL (Linux)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_endpoint(endpoint: str) -> tuple[str, int]:
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError(f"endpoint must look like tcp/HOST:PORT, got {endpoint!r}")
    return host, int(port)


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started: float = 0.0
    log_path: Path | None = None
    gave_up: bool = False


@dataclass
class Supervisor:
    endpoint: str = DEFAULT_ENDPOINT
    site: str = DEFAULT_SITE
    config: str | None = None
    service_args: dict[str, list[str]] = field(default_factory=dict)
    log_dir: Path = field(default_factory=logs_dir)
    services: tuple[str, ...] = STACK
    workers: int = 0  # training workers (python -m trainer_svc.worker), named local-worker-1, -2, ...
    worker_runs: Path | None = None  # where their jobs' runs go (default: theirs, runs/ or $BEAMLOCK_RUNS)
    # A secured router (deploy/router-secure.json5): fresh logins for every role in folder/secrets, and
    # every child logged in as itself.
    secure: bool = False
    children: list[Child] = field(default_factory=list)
    stopping: bool = False

    @property
    def folder(self) -> Path:
        """This stack's own folder under log_dir, named by its port: two stacks from one checkout never
        write the same logs."""
        return self.log_dir / f"stack-{parse_endpoint(self.endpoint)[1]}"

    @property
    def secrets(self) -> Path | None:
        """The logins' folder of a secured stack (services.router_acl.make_passwords)."""
        return self.folder / "secrets" if self.secure else None

    def _spawn(self, child: Child) -> None:
        child.log_path = self.folder / f"{child.name}.log"
        log = child.log_path.open("a")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # Each child in its own process group: a Ctrl-C at the terminal reaches the launcher alone,
        # which then stops the services and the router in order (and does not restart them).
        child.proc = subprocess.Popen(child.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=env, preexec_fn=_die_with_parent, process_group=0)
        log.close()
        child.started = time.monotonic()

    def start(self, timeout_s: float = 20.0) -> None:
        host, port = parse_endpoint(self.endpoint)
        if port_open(host, port):
            raise RuntimeError(f"{self.endpoint} is already in use (another stack running? try --port)")
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.secure:
            from services.router_acl import make_passwords

            make_passwords(self.secrets, force=True)
        py = sys.executable
        router = Child("router", [py, "-m", "services.router", "--listen", self.endpoint, *self._router_config()])
        self.children = [router]
        self._spawn(router)
        deadline = time.monotonic() + timeout_s
        while not port_open(host, port):
            if router.proc.poll() is not None:
                raise RuntimeError(f"router exited: see {router.log_path}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"router did not start listening on {self.endpoint}")
            time.sleep(0.05)
        common = ["--connect", self.endpoint, "--site", self.site] + (["--config", self.config] if self.config else [])
        for name in self.services:
            child = Child(name, [py, "-m", f"{name}_svc", *common, *self._login(name), *self.service_args.get(name, [])])
            self.children.append(child)
            self._spawn(child)
        for i in range(1, self.workers + 1):
            name = f"local-worker-{i}"
            runs = ["--runs", str(self.worker_runs / name)] if self.worker_runs else []
            child = Child(name, [py, "-m", "trainer_svc.worker", *common, *self._login("worker"), "--instance", name,
                                 *runs])
            self.children.append(child)
            self._spawn(child)

    def _router_config(self) -> list[str]:
        if self.secrets is None:
            return []
        from services.router_acl import local_router_config

        path = self.secrets / "router-secure.json5"
        path.write_text(local_router_config(self.secrets), encoding="utf-8")
        return ["--zenoh-config", str(path)]

    def _login(self, service: str) -> list[str]:
        """A child's own login on a secured router (its service's name): nothing on an open one."""
        if self.secrets is None:
            return []
        return ["--user", service, "--password-file", str(self.secrets / f"{service}.password")]

    def poll(self) -> list[str]:
        """Restart children that died (with back-off); returns what happened, for the console."""
        events = []
        if self.stopping:
            return events
        for c in self.children:
            if c.proc is None or c.gave_up or c.proc.poll() is None:
                continue
            code = c.proc.returncode
            if c.restarts >= MAX_RESTARTS:
                c.gave_up = True
                events.append(f"{c.name} exited ({code}) {MAX_RESTARTS} times; not restarting (log: {c.log_path})")
                continue
            if time.monotonic() - c.started < 1.0 * (c.restarts + 1):
                continue  # back off before restarting a child that keeps dying
            c.restarts += 1
            events.append(f"{c.name} exited ({code}); restart {c.restarts}/{MAX_RESTARTS}")
            self._spawn(c)
        return events

    def watch(self, on_event, period_s: float = 0.5) -> None:
        """Supervise in the background: restart crashed children while the caller does other work."""
        import threading

        def loop():
            while not self.stopping:
                for event in self.poll():
                    on_event(event)
                time.sleep(period_s)

        threading.Thread(target=loop, name="supervisor", daemon=True).start()

    def pids(self) -> dict[str, int]:
        return {c.name: c.proc.pid for c in self.children if c.proc and c.proc.poll() is None}

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM services then the router; SIGKILL whatever is still there after the grace period."""
        self.stopping = True
        for group in ([c for c in self.children if c.name != "router"], [c for c in self.children if c.name == "router"]):
            for c in group:
                if c.proc and c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for c in group:
                if not c.proc:
                    continue
                try:
                    c.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    c.proc.kill()
                    c.proc.wait()
