"""python -m services.router: an embedded Zenoh router (what `beamlock up` runs locally)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from services.zenoh_conf import DEFAULT_ENDPOINT, add_limits, make_config
from services.flags import FlagParser, endpoint


def router_settings(listen: list[str] | None, config_file: str | None = None) -> dict:
    """Router mode, multicast off; a config file's own listen endpoints stand unless --listen is given."""
    s: dict = {"mode": "router", "scouting": {"multicast": {"enabled": False}}}
    if listen or not config_file:
        s["listen"] = {"endpoints": listen or [DEFAULT_ENDPOINT]}
    if config_file:
        s["__file__"] = config_file
    add_limits(s)
    return s


def main(argv=None) -> int:
    import zenoh


    p = FlagParser(prog="python -m services.router", description=__doc__)
    p.add_argument("--listen", "-l", action="append", default=None, type=endpoint(listen=True), help=f"endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", default=None, help="a router JSON5 config (auth, ACL, TLS)")
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    settings = router_settings(args.listen, args.zenoh_config)
    try:
        session = zenoh.open(make_config(settings))
    except Exception as exc:
        where = ", ".join(settings.get("listen", {}).get("endpoints", [])) or args.zenoh_config
        print(f"router: cannot start ({where}): {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"router": "up", "listen": settings.get("listen", {}).get("endpoints", args.zenoh_config)}),
          flush=True)
    with session:
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
