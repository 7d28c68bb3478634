"""python -m mount_svc: drives the X-over-Y mount safely."""

import sys

from services.runtime import run_service


def main(argv=None) -> int:
    from mount_svc.service import build

    return run_service("mount", "beamlock mount service: limits, states, watchdog", build, argv)


if __name__ == "__main__":
    sys.exit(main())
