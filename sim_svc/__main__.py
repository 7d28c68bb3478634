"""python -m sim_svc: the simulated telescope hardware and sky."""

import sys

from services.runtime import run_service
from shared.paths import DEFAULT_SCENARIO


def _args(p):
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML loaded at start")
    p.add_argument("--speed", type=float, default=None,
                   help="pace the sim clock at N x real time (default: the scenario's; 0 = as fast as possible)")


def main(argv=None) -> int:
    from sim_svc.service import build

    return run_service("sim", "beamlock simulator: mount and SDR hardware, sky and clock", build, argv, _args)


if __name__ == "__main__":
    sys.exit(main())
