"""python -m trainer_svc: serves the model registry on the bus."""

import sys

from services.runtime import run_service


def _args(p):
    p.add_argument("--models", default=None, help="registry directory (default: the repository's models/)")


def main(argv=None) -> int:
    from trainer_svc.service import build

    return run_service("trainer", "beamlock trainer service: model registry", build, argv, _args)


if __name__ == "__main__":
    sys.exit(main())
