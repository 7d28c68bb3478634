"""python -m viewer_svc: the operator's 3D page in the browser (viser), live from the bus."""

import sys

from services.runtime import run_service
from viewer_svc.options import add_page_args


def add_args(p) -> None:
    add_page_args(p)
    p.add_argument("--environment-map", action="store_true",
                   help="image-based lighting (slow on software-rendered browsers)")


def main(argv=None) -> int:
    from viewer_svc.service import build

    return run_service("viewer", "beamlock viewer: the 3D page", build, argv, extra_args=add_args)


if __name__ == "__main__":
    sys.exit(main())
