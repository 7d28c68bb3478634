"""python -m trainer_svc.worker: a training worker, on any machine that reaches the router."""

import sys

from services.runtime import ServiceSpec
from services.flags import integer


def _args(p):
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="where torch trains (cuda: refused at start if torch sees no GPU)")
    p.add_argument("--threads", type=integer(1, 256), default=1, help="torch threads for a job (default 1)")
    p.add_argument("--runs", default=None, help="where jobs keep their runs (default: runs/, or $BEAMLOCK_RUNS)")


SERVICE = ServiceSpec("worker", "beamlock training worker: takes jobs from the trainer's job board",
                      "trainer_svc.worker.core:build", _args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
