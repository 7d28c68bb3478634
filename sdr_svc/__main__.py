"""python -m sdr_svc: IQ samples in, SNR out."""

import sys

from services.runtime import ServiceSpec

SERVICE = ServiceSpec("sdr", "beamlock SDR service: dwell SNR from IQ samples", "sdr_svc.service:build")


def main(argv=None) -> int:
    return SERVICE.main(argv)


if __name__ == "__main__":
    sys.exit(main())
