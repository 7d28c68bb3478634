"""One helper turns flags, environment and an optional file into a zenoh.Config.

Without a file: client mode, connecting to tcp/127.0.0.1:7447, multicast
scouting off (deployments use a router and explicit endpoints: multicast does
not cross container networks), a 2 s lease.  --mode / --connect / --listen (or
BEAMLOCK_MODE / BEAMLOCK_CONNECT / BEAMLOCK_LISTEN, comma-separated endpoints)
change that.  With a JSON5 file (--zenoh-config or BEAMLOCK_ZENOH_CONFIG) the
file is the base and stands as written, except for what those flags or
variables say explicitly.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("client", "peer", "router"), default=None,
                   help="zenoh session mode (default client, or $BEAMLOCK_MODE)")
    g.add_argument("--connect", "-e", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT}, or $BEAMLOCK_CONNECT)")
    g.add_argument("--listen", "-l", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (or $BEAMLOCK_LISTEN)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a zenoh JSON5 config file (or $BEAMLOCK_ZENOH_CONFIG)")


def _env_list(name: str) -> list[str] | None:
    raw = os.environ.get(name, "").strip()
    return [e.strip() for e in raw.split(",") if e.strip()] or None


def zenoh_settings(args: argparse.Namespace | None = None, *, mode: str | None = None,
                   connect: list[str] | None = None, listen: list[str] | None = None,
                   config_file: str | None = None, wait_for_router: bool = True,
                   lease_ms: int = 2000) -> dict:
    """The effective settings as a plain map (testable without zenoh)."""
    a = vars(args) if args is not None else {}
    mode = mode or a.get("mode") or os.environ.get("BEAMLOCK_MODE") or "client"
    connect = connect or a.get("connect") or _env_list("BEAMLOCK_CONNECT")
    listen = listen or a.get("listen") or _env_list("BEAMLOCK_LISTEN")
    config_file = config_file or a.get("zenoh_config") or os.environ.get("BEAMLOCK_ZENOH_CONFIG")
    if config_file:
        p = Path(config_file)
        if not p.is_file():
            raise ValueError(f"zenoh config file not found: {p}")
        # The file is the base: only what a flag or the environment says explicitly goes over it.
        settings: dict = {"__file__": str(p)}
        explicit_mode = (a.get("mode") or os.environ.get("BEAMLOCK_MODE"))
        if explicit_mode:
            settings["mode"] = explicit_mode
        if connect:
            settings["connect"] = {"endpoints": connect}
        if listen:
            settings["listen"] = {"endpoints": listen}
        return settings
    settings = {"mode": mode, "scouting": {"multicast": {"enabled": False}}}
    if connect or mode == "client":
        settings["connect"] = {"endpoints": connect or [DEFAULT_ENDPOINT]}
        if wait_for_router:
            # Block until the router is up instead of failing at once; reconnect quickly after a cut.
            settings["connect"]["timeout_ms"] = -1
            settings["connect"]["retry"] = {"period_init_ms": 100, "period_max_ms": 500,
                                            "period_increase_factor": 1.5}
    if listen:
        settings["listen"] = {"endpoints": listen}
    # A short lease so a hung process's liveliness token goes within 2 s.
    settings["transport"] = {"link": {"tx": {"lease": lease_ms}}}
    return settings


def make_config(settings: dict):
    """A zenoh.Config from zenoh_settings()."""
    import zenoh

    settings = dict(settings)
    path = settings.pop("__file__", None)
    conf = zenoh.Config.from_file(path) if path else zenoh.Config()
    for key, value in _flatten(settings):
        conf.insert_json5(key, json.dumps(value))
    return conf


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict) and k not in ("retry",):
            yield from _flatten(v, key)
        else:
            yield key, v
