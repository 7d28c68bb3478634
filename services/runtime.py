"""What every service shares to run: arguments, logging, the session, a liveliness
token, a state queryable, and a clean shutdown on SIGINT/SIGTERM.

A service module provides a core factory `build(bus, config, args) -> core`
where the core has `state() -> dict` and `close()`; its `main()` is one call
to :func:`run_service`.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from services.zenoh_conf import add_zenoh_args, make_config, zenoh_settings
from shared.config import Config, ConfigError, load_config
from shared.keys import Keys
from shared.messages import ServiceState

log = logging.getLogger("beamlock")


class Core(Protocol):
    def state(self) -> dict: ...
    def close(self) -> None: ...


def base_parser(service: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {service}_svc", description=description)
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
    """Session, token, state queryable and stop event of one service process."""

    def __init__(self, service: str, args: argparse.Namespace, session=None):
        self.service = service
        self.args = args
        self.instance = args.instance or f"{socket.gethostname()}-{os.getpid()}"
        self.keys = Keys(args.site)
        self.started_t = time.time()
        self.stop_event = threading.Event()
        self.session = session or open_session(args)
        self.bus = Bus(self.session, self.keys, service, self.instance)
        self.worker = Worker(f"{service}-worker")
        self._token = None
        self._state_fn: Callable[[], dict] = dict

    def announce(self, state_fn: Callable[[], dict]) -> None:
        """Serve the state queryable and declare the liveliness token (the service is up)."""
        self._state_fn = state_fn
        self.bus.serve(self.keys.state(self.service), self._serve_state, self.worker)
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.service, self.instance))

    def _serve_state(self, parts, env, msg):
        return ServiceState(service=self.service, instance=self.instance, host=socket.gethostname(),
                            pid=os.getpid(), started_t=self.started_t, state=self._state_fn())

    def install_signals(self) -> None:
        def on_signal(signum, _frame):
            log.info("%s: signal %d, shutting down", self.service, signum)
            self.stop_event.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.bus.close()
        self.worker.close()
        self.session.close()


def run_service(service: str, description: str, build: Callable[[ServiceRuntime, Config], Core],
                argv: list[str] | None = None,
                extra_args: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """The whole `main()` of a service process."""
    parser = base_parser(service, description)
    if extra_args:
        extra_args(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level, service)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"{service}: configuration error: {exc}", file=sys.stderr)
        return 2
    # One site name: the one that scopes the keys is the one in the configuration.
    args.site = args.site or config.site.name
    config = dataclasses.replace(config, site=dataclasses.replace(config.site, name=args.site))
    rt = ServiceRuntime(service, args)
    rt.install_signals()
    core: Any = None
    try:
        core = build(rt, config)
        rt.announce(core.state)
        log.info("%s up as %s on site %s", service, rt.instance, args.site)
        rt.stop_event.wait()
    except (ConfigError, ValueError) as exc:
        print(f"{service}: {exc}", file=sys.stderr)
        return 2
    finally:
        if core is not None:
            core.close()
        rt.close()
    return 0


def new_id() -> str:
    return uuid.uuid4().hex[:12]
