"""python -m agent_svc: runs tracking sessions (scan, aim, record)."""

import sys

from services.runtime import run_service


def main(argv=None) -> int:
    from agent_svc.service import build

    return run_service("agent", "beamlock agent: the scan/track loop", build, argv)


if __name__ == "__main__":
    sys.exit(main())
