"""IQ sources: one small interface (base.IqSource); [receiver] source picks one.

sim: the simulator's receiver link; iio: an AD9361 through pyadi-iio; rtlsdr: an RTL-SDR through
pyrtlsdr; sigmf: a recording played back.  The device sources check their settings here, at start
(a setting the device cannot take is a configuration error), and open the device at the first dwell.
"""

from sdr_svc.sources.base import IqSource, SourceError


def make_source(name: str, rt, receiver=None) -> IqSource:
    if name == "sim":
        from sdr_svc.sources.sim import SimIqSource

        return SimIqSource(rt.bus)
    if name == "iio":
        from sdr_svc.sources.device import DeviceSource
        from sdr_svc.sources.iio import iio_settings, open_iio

        iio_settings(receiver)
        return DeviceSource("iio", receiver, lambda: open_iio(receiver))
    if name == "rtlsdr":
        from sdr_svc.sources.device import DeviceSource
        from sdr_svc.sources.rtl import open_rtlsdr, rtlsdr_settings

        rtlsdr_settings(receiver)
        return DeviceSource("rtlsdr", receiver, lambda: open_rtlsdr(receiver))
    if name == "sigmf":
        from sdr_svc.sources.sigmf_file import SigmfSource

        return SigmfSource(receiver)
    raise ValueError(f"unknown IQ source {name!r}; known: sim, iio, rtlsdr, sigmf")


def describe(name: str, receiver) -> str:
    """The receiver in a few words (a recording's core:hw)."""
    if name == "iio":
        return f"AD9361 (pyadi-iio) at {receiver.uri}"
    if name == "rtlsdr":
        from sdr_svc.sources.rtl import device_name

        return f"RTL-SDR (pyrtlsdr) at {device_name(receiver)}"
    if name == "sigmf":
        return f"SigMF playback of {receiver.sigmf_path}"
    return "beamlock simulator (sim_svc)"


__all__ = ["IqSource", "SourceError", "describe", "make_source"]
