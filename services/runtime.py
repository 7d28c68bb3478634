"""What every service shares to run: arguments, logging, the session, a liveliness
token, a state queryable, and a clean shutdown on SIGINT/SIGTERM.

A service module provides a core factory `build(runtime, config) -> core`
where the core has `state() -> dict` and `close()`; its `main()` is one call
to :func:`run_service`.  :func:`start_service` does all of it but the wait, over
any transport: the unit tests start services on an in-memory bus with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import gc
import importlib
import logging
import os
import signal
import socket
import sys
import threading
import time
import uuid
from typing import Any, Callable, Protocol

from services.bus import Bus, Worker
from services.transport import Transport, ZenohTransport
from services.zenoh_conf import add_zenoh_args, make_config, zenoh_settings
from shared.config import Config, ConfigError, load_config
from shared.protocol.keys import Keys
from shared.protocol.messages import ServiceState
from services.flags import FlagParser

log = logging.getLogger("beamlock")


class Core(Protocol):
    def state(self) -> dict: ...
    def close(self) -> None: ...


def base_parser(service: str, description: str) -> argparse.ArgumentParser:
    p = FlagParser(prog=f"python -m {service}_svc", description=description)
    p.add_argument("--site", default=os.environ.get("BEAMLOCK_SITE") or None,
                   help="site name scoping every key (default: the config's [site] name, kmitl; or $BEAMLOCK_SITE)")
    p.add_argument("--instance", default=None, help="instance name (default <host>-<pid>)")
    p.add_argument("--config", default=os.environ.get("BEAMLOCK_CONFIG") or None, metavar="TOML",
                   help="configuration file (site, mount, receiver, sim sections)")
    p.add_argument("--log-level", default=os.environ.get("BEAMLOCK_LOG", "INFO"))
    add_zenoh_args(p)
    return p


def setup_logging(level: str, service: str) -> None:
    logging.basicConfig(level=getattr(logging, str(level).upper(), logging.INFO),
                        format=f"%(asctime)s {service:>9} %(levelname)-7s %(message)s", stream=sys.stderr)


def open_session(args: argparse.Namespace | None = None, **overrides):
    import zenoh

    return zenoh.open(make_config(zenoh_settings(args, **overrides)))


class ServiceRuntime:
    """Transport, bus, token and state queryable of one service (a process, or a unit test's)."""

    def __init__(self, service: str, args: argparse.Namespace, transport: Transport | None = None):
        self.service = service
        self.args = args
        self.instance = args.instance or f"{socket.gethostname()}-{os.getpid()}"
        self.keys = Keys(args.site)
        self.started_t = time.time()
        self.transport = transport or ZenohTransport(open_session(args))
        # Its commands are signed with the login it opened with (--user, else $BEAMLOCK_USER).
        self.bus = Bus(self.transport, self.keys, service, self.instance, login=getattr(args, "user", None))
        self.worker = Worker(f"{service}-worker")
        self._token = None
        self._state_fn: Callable[[], dict] = dict

    def announce(self, state_fn: Callable[[], dict]) -> None:
        """Serve the state queryable and declare the liveliness token (the service is up)."""
        self._state_fn = state_fn
        self.bus.serve(self.keys.state(self.service), self._serve_state, self.worker)
        self._token = self.bus.declare_token(self.keys.alive(self.service, self.instance))

    def _serve_state(self, parts, env, msg):
        return ServiceState(service=self.service, instance=self.instance, host=socket.gethostname(),
                            pid=os.getpid(), started_t=self.started_t, state=self._state_fn())

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.bus.close()
        self.worker.close()
        self.transport.close()


@dataclasses.dataclass
class Running:
    """A started service: its runtime and core (what start_service returns)."""

    runtime: ServiceRuntime
    core: Any

    def stop(self) -> None:
        """Close the core, then the runtime: its token goes, as when the process exits."""
        try:
            self.core.close()
        finally:
            self.runtime.close()


def parse_service_args(service: str, description: str, argv: list[str] | None,
                       extra_args: Callable[[argparse.ArgumentParser], None] | None = None
                       ) -> tuple[argparse.Namespace, Config]:
    """The service's flags and its configuration (raises ConfigError with the reason)."""
    parser = base_parser(service, description)
    if extra_args:
        extra_args(parser)
    args = parser.parse_args(argv)
    config = load_config(args.config)
    # One site name: the one that scopes the keys is the one in the configuration.
    args.site = args.site or config.site.name
    config = dataclasses.replace(config, site=dataclasses.replace(config.site, name=args.site))
    return args, config


def start_service(service: str, build: Callable[[ServiceRuntime, Config], Core], args: argparse.Namespace,
                  config: Config, transport: Transport | None = None) -> Running:
    """Build the core, serve its state and declare its token; a failed build closes the runtime."""
    rt = ServiceRuntime(service, args, transport)
    try:
        core = build(rt, config)
    except BaseException:
        rt.close()
        raise
    rt.announce(core.state)
    log.info("%s up as %s on site %s", service, rt.instance, args.site)
    return Running(rt, core)


@dataclasses.dataclass(frozen=True)
class ServiceSpec:
    """What `python -m <name>_svc` runs, declared once in its __main__: `main()` for the process,
    `start()` for the same service in this process over any transport (the unit tests)."""

    name: str
    description: str
    build: str  # "module:function" of the core factory, imported only when the service starts
    extra_args: Callable[[argparse.ArgumentParser], None] | None = None

    def factory(self, rt: ServiceRuntime, config: Config) -> Core:
        module, _, fn = self.build.partition(":")
        return getattr(importlib.import_module(module), fn)(rt, config)

    def main(self, argv: list[str] | None = None) -> int:
        return run_service(self.name, self.description, self.factory, argv, self.extra_args)

    def start(self, argv: list[str] | None = None, transport: Transport | None = None) -> Running:
        args, config = parse_service_args(self.name, self.description, argv, self.extra_args)
        return start_service(self.name, self.factory, args, config, transport)


def run_service(service: str, description: str, build: Callable[[ServiceRuntime, Config], Core],
                argv: list[str] | None = None,
                extra_args: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """The whole `main()` of a service process."""
    try:
        args, config = parse_service_args(service, description, argv, extra_args)
    except ConfigError as exc:
        print(f"{service}: configuration error: {exc}", file=sys.stderr)
        return 2
    setup_logging(args.log_level, service)
    stop = threading.Event()
    install_signals(service, stop)
    try:
        running = start_service(service, build, args, config)
    except (ConfigError, ValueError) as exc:
        print(f"{service}: {exc}", file=sys.stderr)
        return 2
    try:
        stop.wait()
    finally:
        running.stop()
        # What is left is the interpreter's exit, whose collections go over every object still alive
        # again and again (after a training job, torch's and SB3's: about 2 s).  Those objects are freed
        # with their modules all the same; only unreachable cycles are left to the OS.
        gc.freeze()
    return 0


def install_signals(service: str, stop: threading.Event) -> None:
    """SIGINT and SIGTERM end the service cleanly (its own handlers, in the background too)."""
    def on_signal(signum, _frame):
        log.info("%s: signal %d, shutting down", service, signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # `kill -USR1 <pid>` writes every thread's stack to the service's log: what a hung service waits on.
    faulthandler.register(signal.SIGUSR1, all_threads=True)


def new_id() -> str:
    return uuid.uuid4().hex[:12]
