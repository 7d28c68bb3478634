"""python -m mount_svc: drives the X-over-Y mount safely."""

import sys

from services.runtime import ServiceSpec

SERVICE = ServiceSpec("mount", "beamlock mount service: limits, states, watchdog", "mount_svc.service:build")


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
