"""python -m viewer_svc: the operator's 3D page in the browser (viser), live from the bus."""

import sys

from services.runtime import ServiceSpec
from viewer_svc.options import add_page_args


def add_args(p) -> None:
    add_page_args(p)
    p.add_argument("--environment-map", action="store_true",
                   help="image-based lighting (slow on software-rendered browsers)")


SERVICE = ServiceSpec("viewer", "beamlock viewer: the 3D page", "viewer_svc.service:build", add_args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
