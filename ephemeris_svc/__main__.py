"""python -m ephemeris_svc: where targets are (catalogue, RA/Dec, fixed, TLE, random walk)."""

import sys

from services.runtime import run_service


def main(argv=None) -> int:
    from ephemeris_svc.service import build_service

    return run_service("ephemeris", "beamlock ephemeris service", build_service, argv)


if __name__ == "__main__":
    sys.exit(main())
