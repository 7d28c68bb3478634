"""IQ sources: one small interface (base.IqSource); [receiver] source picks one by its name
(shared.config.RECEIVER_SOURCES), each with its factory and its description here.

sim: the simulator's receiver link; iio: an AD9361 through pyadi-iio; rtlsdr: an RTL-SDR through
pyrtlsdr; sigmf: a recording played back.  The device sources check their settings here, at start
(a setting the device cannot take is a configuration error), and open the device at the first dwell.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from sdr_svc.sources.base import IqSource, SourceError
from shared.config import RECEIVER_SOURCES


def _sim(rt, receiver) -> IqSource:
    from sdr_svc.sources.sim import SimIqSource

    return SimIqSource(rt.bus)


def _iio(rt, receiver) -> IqSource:
    from sdr_svc.sources.device import DeviceSource
    from sdr_svc.sources.iio import iio_settings, open_iio

    iio_settings(receiver)
    return DeviceSource("iio", receiver, lambda: open_iio(receiver))


def _rtlsdr(rt, receiver) -> IqSource:
    from sdr_svc.sources.device import DeviceSource
    from sdr_svc.sources.rtl import open_rtlsdr, rtlsdr_settings

    rtlsdr_settings(receiver)
    return DeviceSource("rtlsdr", receiver, lambda: open_rtlsdr(receiver))


def _sigmf(rt, receiver) -> IqSource:
    from sdr_svc.sources.sigmf_file import SigmfSource

    return SigmfSource(receiver)


def _rtlsdr_name(receiver) -> str:
    from sdr_svc.sources.rtl import device_name

    return f"RTL-SDR (pyrtlsdr) at {device_name(receiver)}"


@dataclass(frozen=True)
class SourceKind:
    make: Callable[..., IqSource]          # (runtime, receiver config) -> the source
    describe: Callable[..., str]           # receiver config -> the receiver in a few words (a recording's core:hw)


SOURCES = {
    "sim": SourceKind(_sim, lambda receiver: "beamlock simulator (sim_svc)"),
    "iio": SourceKind(_iio, lambda receiver: f"AD9361 (pyadi-iio) at {receiver.uri}"),
    "rtlsdr": SourceKind(_rtlsdr, _rtlsdr_name),
    "sigmf": SourceKind(_sigmf, lambda receiver: f"SigMF playback of {receiver.sigmf_path}"),
}
assert tuple(SOURCES) == RECEIVER_SOURCES, "an IQ source without a factory, or a factory without a name"


def _kind(name: str) -> SourceKind:
    kind = SOURCES.get(name)
    if kind is None:
        raise ValueError(f"unknown IQ source {name!r}; known: {', '.join(SOURCES)}")
    return kind


def make_source(name: str, rt, receiver=None) -> IqSource:
    return _kind(name).make(rt, receiver)


def describe(name: str, receiver) -> str:
    """The receiver in a few words (a recording's core:hw)."""
    return _kind(name).describe(receiver)


__all__ = ["SOURCES", "IqSource", "SourceError", "describe", "make_source"]
