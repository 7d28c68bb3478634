"""python -m trainer_svc: serves the model registry on the bus."""

import sys

from services.runtime import ServiceSpec


def _args(p):
    p.add_argument("--models", default=None, help="registry directory (default: the repository's models/)")


SERVICE = ServiceSpec("trainer", "beamlock trainer service: model registry", "trainer_svc.service:build", _args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
