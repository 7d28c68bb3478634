"""python -m agent_svc: runs tracking sessions (scan, aim, record)."""

import sys

from agent_svc.telescope import OUTAGE_BUDGET_S
from services.runtime import ServiceSpec
from services.flags import real


def add_args(p) -> None:
    p.add_argument("--sessions", default=None, metavar="DIR",
                   help="where session records go (default: $BEAMLOCK_SESSIONS, or sessions/ in the repository)")
    p.add_argument("--outage-budget", type=real(0.0, 3600.0), default=OUTAGE_BUDGET_S, metavar="S",
                   help=f"how long a session waits for a lost service before it ends in ERROR (default "
                        f"{OUTAGE_BUDGET_S:g} s)")


SERVICE = ServiceSpec("agent", "beamlock agent: the scan/track loop", "agent_svc.service:build", add_args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
