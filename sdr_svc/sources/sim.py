"""The sim source: receives a dwell's IQ samples from sim_svc's receiver hardware link."""

from __future__ import annotations

import numpy as np

from sdr_svc.sources.base import IqCapture, SourceError
from services.bus import Bus, BusError
from shared.protocol.messages import HwIq, HwIqRequest, Reply


class SimIqSource:
    def __init__(self, bus: Bus):
        self.bus = bus

    def capture(self, duration_s: float) -> IqCapture:
        try:
            out = self.bus.request(self.bus.keys.hw("sdr", "iq"), HwIqRequest(duration_s=duration_s),
                                   timeout=max(30.0, 2 * duration_s + 10.0))
        except BusError as exc:
            raise SourceError(f"sim receiver link: {exc}") from None
        if isinstance(out, Reply):
            raise SourceError(f"sim receiver link rejected the capture: {out.reason}")
        assert isinstance(out, HwIq)
        return IqCapture(out.t_start, out.t_end, out.sample_rate_hz, out.carrier_bin,
                         np.frombuffer(out.iq, dtype="<c8"))

    def close(self) -> None:
        pass
