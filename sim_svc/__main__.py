"""python -m sim_svc: the simulated telescope hardware and sky."""

import sys

from services.runtime import ServiceSpec
from shared.paths import DEFAULT_SCENARIO
from services.flags import real


def _args(p):
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML loaded at start")
    p.add_argument("--speed", type=real(0.0, 10_000.0), default=None,
                   help="pace the sim clock at N x real time (default: the scenario's; 0 = as fast as possible)")


SERVICE = ServiceSpec("sim", "beamlock simulator: mount and SDR hardware, sky and clock", "sim_svc.service:build", _args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
