"""python -m trainer_svc: serves the model registry on the bus."""

import sys

from services.runtime import ServiceSpec


def _args(p):
    p.add_argument("--models", default=None,
                   help="where jobs' models are registered (default $BEAMLOCK_MODELS, else .beamlock/models/); "
                        "the shipped models/ are listed too, and never written")


SERVICE = ServiceSpec("trainer", "beamlock trainer service: model registry", "trainer_svc.service:build", _args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
