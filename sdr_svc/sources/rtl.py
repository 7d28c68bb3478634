"""An RTL-SDR dongle (RTL2832U with an R820T/R828D tuner) through pyrtlsdr.

`rtlsdr_settings` is the mapping from [receiver] to pyrtlsdr's properties, pure and checked against
the dongle's limits; `open_rtlsdr` opens the dongle by index or serial and applies it, or says in one
line why it cannot.
"""

from __future__ import annotations

import warnings

import numpy as np

from sdr_svc.sources.base import SourceError
from shared.config import ConfigError

FREQ_HZ = (24e6, 1766e6)                   # R820T tuning range
RATE_RANGES_HZ = ((225_001.0, 300_000.0), (900_001.0, 3_200_000.0))  # what the RTL2832U resamples to
GAIN_DB = (0.0, 50.0)                      # the R820T's gain steps run 0-49.6 dB; the nearest is taken
READ_QUANTUM = 256                         # samples: librtlsdr reads whole 512-byte USB packets
STALE_SAMPLES = 8 * READ_QUANTUM           # dropped from each read: the dongle's FIFO from before the dwell


def rtlsdr_settings(receiver) -> dict:
    """pyrtlsdr property -> value, in the order they are set."""
    rate = receiver.sample_rate_hz * receiver.decimation
    if not any(lo <= rate <= hi for lo, hi in RATE_RANGES_HZ):
        raise ConfigError(f"[receiver] sample_rate_hz: the device sample rate (sample_rate_hz x decimation) "
                          f"{rate / 1e6:g} MS/s is not one an RTL-SDR takes (0.225001-0.3 or 0.900001-3.2 MS/s)")
    if not FREQ_HZ[0] <= receiver.lo_hz <= FREQ_HZ[1]:
        raise ConfigError(f"[receiver] lo_hz: {receiver.lo_hz / 1e6:g} MHz is outside an RTL-SDR's "
                          f"{FREQ_HZ[0] / 1e6:g}-{FREQ_HZ[1] / 1e6:g} MHz")
    if receiver.gain_mode not in ("manual", "auto"):
        raise ConfigError(f"[receiver] gain_mode: {receiver.gain_mode!r} is not an RTL-SDR gain mode; "
                          "known: manual, auto")
    out: dict = {"sample_rate": int(round(rate)), "center_freq": int(round(receiver.lo_hz))}
    if receiver.gain_mode == "auto":
        out["gain"] = "auto"
    else:
        if not GAIN_DB[0] <= receiver.gain_db <= GAIN_DB[1]:
            raise ConfigError(f"[receiver] gain_db: {receiver.gain_db:g} dB is outside an RTL-SDR's "
                              f"{GAIN_DB[0]:g}-{GAIN_DB[1]:g} dB")
        out["gain"] = float(receiver.gain_db)
    if receiver.ppm:  # librtlsdr refuses to set the correction it already has (0 at open)
        out["freq_correction"] = int(receiver.ppm)
    return out


def read_size(n: int) -> int:
    """Samples to ask librtlsdr for, to keep n after dropping the stale ones."""
    total = n + STALE_SAMPLES
    return -(-total // READ_QUANTUM) * READ_QUANTUM


def device_name(receiver) -> str:
    return f"serial {receiver.serial}" if receiver.serial else f"device index {receiver.device_index}"


class RtlDriver:
    def __init__(self, dev):
        self.dev = dev

    def read(self, n: int):
        x = np.asarray(self.dev.read_samples(read_size(n)))
        return x[STALE_SAMPLES:STALE_SAMPLES + n]

    def close(self) -> None:
        self.dev.close()


def open_rtlsdr(receiver) -> RtlDriver:
    settings = rtlsdr_settings(receiver)
    name = device_name(receiver)
    try:
        with warnings.catch_warnings():  # pyrtlsdr imports pkg_resources, which warns it is deprecated
            warnings.simplefilter("ignore")
            import rtlsdr
    except Exception as exc:  # no pyrtlsdr, or no librtlsdr (Debian: librtlsdr0)
        raise SourceError(f"receiver rtlsdr: pyrtlsdr cannot load ({' '.join(str(exc).split())})") from None
    try:
        if receiver.serial:
            dev = rtlsdr.RtlSdr(serial_number=receiver.serial)
        else:
            dev = rtlsdr.RtlSdr(device_index=receiver.device_index)
    except Exception as exc:
        raise SourceError(f"receiver rtlsdr: no RTL-SDR at {name} ({' '.join(str(exc).split())})") from None
    try:
        for prop, value in settings.items():
            setattr(dev, prop, value)
    except Exception as exc:
        try:
            dev.close()
        except Exception:
            pass
        raise SourceError(f"receiver rtlsdr: the RTL-SDR at {name} refused its settings "
                          f"({' '.join(str(exc).split())})") from None
    return RtlDriver(dev)
