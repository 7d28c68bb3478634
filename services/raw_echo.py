"""A bare Zenoh echo, the yardstick of `beamlock bench --perf`: a queryable that answers every
query at once with a fixed payload, and plain gets timed against it.

Nothing of beamlock's layer is on this path (no envelope, no msgpack, no validation, no worker
queue, no handler), and nothing of Zenoh's differs from the Bus's: the same `session.get` with
its `timeout` and Zenoh's default consolidation, the same `query.reply` (default QoS: BLOCK, as
services.transport replies) then `query.drop()`, and the first good reply ends the wait, as
`Bus.request` ends on its first good answer.  The mount's round trip over the round trip here
is then what beamlock's layer costs.

    python -m services.raw_echo --connect tcp/127.0.0.1:PORT --site SITE --reply-bytes N

serves `echo_key(Keys(SITE))` in its own process, on its own session (the settings every service
gets from services.zenoh_conf), until SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from services.zenoh_conf import add_zenoh_args, make_config, zenoh_settings
from shared.protocol.keys import Keys
from services.flags import FlagParser, integer


ECHO_ROOT = "zenoh-raw"


def echo_key(keys: Keys) -> str:
    """The echo's key, about as long as the mount's command keys.  It is outside the beamlock/
    tree on purpose: it carries no envelope and is no subject of shared/protocol/subjects.py, so nothing
    that listens on beamlock/** (a wildcard subscriber, `beamlock echo`) sees it."""
    return f"{ECHO_ROOT}/{keys.site}/echo/heartbeat"


def declare_echo(session, key: str, reply: bytes):
    """A queryable on key answering each query with `reply` in Zenoh's callback; returns its handle
    (keep it: the queryable goes with it)."""

    def on_query(query) -> None:
        try:
            query.reply(query.key_expr, reply)
        finally:
            query.drop()

    return session.declare_queryable(key, on_query)


def ask_once(session, key: str, payload: bytes | None, timeout: float) -> bytes | None:
    """The first good reply's payload to one get, or None if none came within timeout (seconds)."""
    for r in session.get(key, payload=payload, timeout=timeout):
        if r.ok is not None:
            return r.ok.payload.to_bytes()
    return None


def round_trip_ms(session, key: str, payload: bytes | None, timeout: float) -> float | None:
    """One timed get, in ms, to its first good reply; None if none came within timeout."""
    t0 = time.perf_counter()
    got = ask_once(session, key, payload, timeout)
    return None if got is None else (time.perf_counter() - t0) * 1e3


def wait_ready(session, key: str, timeout_s: float = 20.0, each_s: float = 0.5) -> bool:
    """Whether an echo answered on key within timeout_s (gets of each_s until one does)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ask_once(session, key, None, min(each_s, max(0.05, deadline - time.monotonic()))) is not None:
            return True
    return False


def main(argv=None) -> int:
    import zenoh

    p = FlagParser(prog="python -m services.raw_echo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--site", required=True, help="the site whose echo key to serve")
    p.add_argument("--reply-bytes", type=integer(0, 1 << 20), default=64, help="size of the reply payload (default 64)")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    key = echo_key(Keys(args.site))
    with zenoh.open(make_config(zenoh_settings(args))) as session:
        handle = declare_echo(session, key, b"\x00" * max(0, args.reply_bytes))
        print(json.dumps({"raw_echo": key, "reply_bytes": args.reply_bytes}), flush=True)
        stop.wait()
        handle.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
