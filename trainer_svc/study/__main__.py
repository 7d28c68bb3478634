"""python -m trainer_svc.study: the Optuna study server the training workers tune through."""

import sys

from services.runtime import ServiceSpec
from services.flags import port


def _args(p):
    p.add_argument("--db", default="runs/tune/studies.db", help="the studies' sqlite file (default runs/tune/studies.db)")
    p.add_argument("--host", default="127.0.0.1", help="the address the gRPC proxy listens on (0.0.0.0: every one)")
    p.add_argument("--port", type=port(allow_zero=False), default=13000, help="its port (default 13000)")
    p.add_argument("--advertise", default=None,
                   help="the host name the workers reach it by, in its grpc:// URL (default --host)")


SERVICE = ServiceSpec("study", "beamlock study server: Optuna's gRPC storage proxy, with heartbeats from the "
                               "workers' liveliness", "trainer_svc.study_server:build", _args)


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
