"""python -m viewer_svc: the operator's 3D page in the browser (viser), live from the bus."""

import sys

from services.runtime import run_service
from shared.paths import DEFAULT_SCENARIO, VIEWER_TARGETS


def add_args(p) -> None:
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO),
                   help="scenario the page's Start button runs (its window, site and settings); "
                        "the target dropdown replaces its target")
    p.add_argument("--targets", default=str(VIEWER_TARGETS),
                   help="TOML of extra targets (TLEs, RA/Dec...) listed after the catalogue; '' for none")
    p.add_argument("--host", default="127.0.0.1", help="address the page is served on (0.0.0.0 to expose it)")
    p.add_argument("--http-port", type=int, default=8080, help="port of the page (0: a free one)")
    p.add_argument("--rate", type=float, default=4.0, help="page updates per second")
    p.add_argument("--environment-map", action="store_true",
                   help="image-based lighting (slow on software-rendered browsers)")


def main(argv=None) -> int:
    from viewer_svc.service import build

    return run_service("viewer", "beamlock viewer: the 3D page", build, argv, extra_args=add_args)


if __name__ == "__main__":
    sys.exit(main())
