"""python -m ephemeris_svc: where targets are (catalogue, RA/Dec, fixed, TLE, random walk)."""

import sys

from services.runtime import ServiceSpec

SERVICE = ServiceSpec("ephemeris", "beamlock ephemeris service", "ephemeris_svc.service:build_service")


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
