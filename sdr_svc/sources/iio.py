"""An AD9361 (the paper's ZedBoard + FMCOMMS, or an ADALM-Pluto) through IIO with pyadi-iio.

`iio_settings` is the whole mapping from [receiver] to the driver's attributes, pure and checked
against the chip's limits; `open_iio` applies it to a device, or says in one line why there is none.
"""

from __future__ import annotations

from shared.config import ConfigError

from sdr_svc.sources.base import SourceError
from sdr_svc.sources.decimate import needed

LO_HZ = (70e6, 6e9)            # AD9361 tuning range (an AD9363 / stock Pluto tunes 325 MHz-3.8 GHz)
RATE_HZ = (521e3, 61.44e6)     # pyadi-iio loads a decimating FIR filter below 2.083 MS/s, down to 521 kS/s
BANDWIDTH_HZ = (200e3, 56e6)   # the analog receive filter
GAIN_DB = (-3.0, 71.0)         # manual gain below 1.3 GHz; the chip allows less above
READ_TIMEOUT_MS = 5000
GAIN_MODES = {"manual": "manual", "slow_attack": "slow_attack", "fast_attack": "fast_attack", "hybrid": "hybrid"}


def _check(what: str, value: float, limits: tuple[float, float], unit: str, scale: float, key: str) -> None:
    lo, hi = limits
    if not lo <= value <= hi:
        raise ConfigError(f"[receiver] {key}: {what} {value / scale:g} {unit} is outside the AD9361's "
                          f"{lo / scale:g}-{hi / scale:g} {unit}")


def iio_settings(receiver) -> dict:
    """pyadi-iio attribute -> value, in the order they are set (the rate first: it reloads filters)."""
    rate = receiver.sample_rate_hz * receiver.decimation
    bandwidth = receiver.rf_bandwidth_hz or rate
    _check("the device sample rate (sample_rate_hz x decimation)", rate, RATE_HZ, "MS/s", 1e6, "sample_rate_hz")
    _check("rf_bandwidth_hz" if receiver.rf_bandwidth_hz else "the RF bandwidth (= the device sample rate)",
           bandwidth, BANDWIDTH_HZ, "MHz", 1e6, "rf_bandwidth_hz")
    _check("lo_hz", receiver.lo_hz, LO_HZ, "MHz", 1e6, "lo_hz")
    if receiver.gain_mode not in GAIN_MODES:
        raise ConfigError(f"[receiver] gain_mode: {receiver.gain_mode!r} is not an AD9361 gain mode; "
                          f"known: {', '.join(GAIN_MODES)}")
    out = {"sample_rate": int(round(rate)), "rx_rf_bandwidth": int(round(bandwidth)),
           "rx_lo": int(round(receiver.lo_hz)), "gain_control_mode_chan0": GAIN_MODES[receiver.gain_mode]}
    if receiver.gain_mode == "manual":
        _check("gain_db", receiver.gain_db, GAIN_DB, "dB", 1.0, "gain_db")
        out["rx_hardwaregain_chan0"] = float(receiver.gain_db)
    out["rx_buffer_size"] = needed(receiver.samples_per_dwell, receiver.decimation)
    return out


class IioDriver:
    def __init__(self, dev, uri: str):
        self.dev, self.uri = dev, uri

    def read(self, n: int):
        # A fresh buffer each dwell: the one kept from the last dwell holds samples from before the move.
        self.dev.rx_destroy_buffer()
        x = self.dev.rx()
        if len(x) < n:
            raise OSError(f"short read: {len(x)} of {n} samples")
        return x[:n] / 2048.0  # 12-bit ADC codes to about +-1 (the SNR does not depend on the scale)

    def close(self) -> None:
        self.dev.rx_destroy_buffer()
        self.dev = None


def open_iio(receiver) -> IioDriver:
    settings = iio_settings(receiver)
    uri = receiver.uri
    try:
        import adi
    except Exception as exc:  # no pyadi-iio, or no libiio C library (Debian: libiio0)
        raise SourceError(f"receiver iio: pyadi-iio cannot load ({' '.join(str(exc).split())})") from None
    try:
        # ad9364: one receive channel (RX1) of any AD936x, the Pluto's AD9363 included.
        dev = adi.ad9364(uri=uri)
    except Exception as exc:
        raise SourceError(f"receiver iio: no AD9361 answers at {uri} ({' '.join(str(exc).split())})") from None
    try:
        dev.ctx.set_timeout(READ_TIMEOUT_MS)  # a device that goes away fails the dwell, not hangs it
        dev.rx_enabled_channels = [0]
        for name, value in settings.items():
            setattr(dev, name, value)
    except Exception as exc:
        raise SourceError(f"receiver iio: the AD9361 at {uri} refused its settings "
                          f"({' '.join(str(exc).split())})") from None
    return IioDriver(dev, uri)
