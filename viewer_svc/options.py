"""The page's options, declared once: `python -m viewer_svc`, `beamlock viewer` and
`beamlock up --viewer-host/--viewer-port` all take them and their defaults from here.

No viser or Zenoh here, so the CLI can build its parser without loading either.
"""

from __future__ import annotations

import argparse

from shared.paths import DEFAULT_SCENARIO, VIEWER_TARGETS
from services.flags import port, real

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
DEFAULT_RATE_HZ = 4.0


def add_page_args(p: argparse.ArgumentParser, port_flag: str = "--http-port") -> None:
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO),
                   help="scenario the page's Start button runs (its window, site and settings; the target list "
                        "replaces its target); must match the stack's configuration")
    p.add_argument("--targets", default=str(VIEWER_TARGETS),
                   help="TOML of extra targets (TLEs, RA/Dec...) listed after the catalogue; '' for none")
    p.add_argument("--host", default=DEFAULT_HOST, help="address the page is served on (0.0.0.0 to expose it)")
    p.add_argument(port_flag, dest="http_port", metavar="PORT", type=port(), default=DEFAULT_PORT,
                   help="port of the page (0: a free one)")
    p.add_argument("--rate", type=real(0.0, 60.0, open_lo=True), default=DEFAULT_RATE_HZ, help="page updates per second")


def page_argv(args: argparse.Namespace) -> list[str]:
    """The options add_page_args parsed, as the flags of `python -m viewer_svc`."""
    return ["--scenario", args.scenario, "--targets", args.targets, "--host", args.host,
            "--http-port", str(args.http_port), "--rate", str(args.rate)]
