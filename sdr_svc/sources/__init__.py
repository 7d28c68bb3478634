"""IQ sources: one small interface; `sim` is the first (AD9361 via IIO and SigMF playback follow)."""

from sdr_svc.sources.base import IqSource, SourceError


def make_source(name: str, rt) -> IqSource:
    if name == "sim":
        from sdr_svc.sources.sim import SimIqSource

        return SimIqSource(rt.bus)
    raise ValueError(f"unknown IQ source {name!r}; known: sim")


__all__ = ["IqSource", "SourceError", "make_source"]
