"""python -m sdr_svc: IQ samples in, SNR out."""

import sys

from services.runtime import run_service


def main(argv=None) -> int:
    from sdr_svc.service import build

    return run_service("sdr", "beamlock SDR service: dwell SNR from IQ samples", build, argv)


if __name__ == "__main__":
    sys.exit(main())
