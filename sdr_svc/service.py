"""sdr_svc on the bus: dwell requests answered with the SNR; the SNR stream."""

from __future__ import annotations

from sdr_svc.estimator import SnrEstimator
from sdr_svc.sources import SourceError, make_source
from services.runtime import ServiceRuntime
from shared.config import to_dict
from shared.messages import DwellRequest, Reply, SnrMeasurement


class SdrService:
    def __init__(self, rt: ServiceRuntime, config):
        self.rt = rt
        self.receiver = config.receiver
        self.source = make_source(config.receiver.source, rt)
        r = config.receiver
        self.estimator = SnrEstimator(r.carrier_bin, r.search_bins, r.floor_dwells)
        self.dwells = 0
        self.last: dict = {}
        rt.bus.serve(rt.keys.cmd_all("sdr"), self.on_command, rt.worker)

    def on_command(self, parts, env, msg):
        if parts.name == "dwell" and isinstance(msg, DwellRequest):
            return self.on_dwell(msg)
        if parts.name == "reset":
            # A new session: forget the averaged noise floor of the last one.
            self.estimator.reset()
            return Reply(accepted=True, reason="noise floor reset")
        return Reply(accepted=False, reason=f"unknown verb {parts.name!r} or wrong message; known: dwell "
                                            "(sdr.dwell), reset (command)")

    def config(self) -> dict:
        return {"receiver": to_dict(self.receiver)}

    def on_dwell(self, req: DwellRequest):
        try:
            cap = self.source.capture(req.duration_s)
        except SourceError as exc:
            return Reply(accepted=False, reason=str(exc), cmd_id=req.dwell_id)
        est = self.estimator(cap.iq, cap.carrier_bin)
        self.dwells += 1
        m = SnrMeasurement(dwell_id=req.dwell_id or self.dwells, label=req.label, t_start=cap.t_start,
                           t_end=cap.t_end, snr_db=est.snr_db, snr_linear=est.snr_linear,
                           carrier_power=est.carrier_power, noise_power=est.noise_power,
                           n_samples=int(cap.iq.size))
        self.rt.bus.publish(self.rt.keys.tm("sdr", "snr"), m, t=cap.t_end)
        self.last = {"snr_db": est.snr_db, "t_end": cap.t_end}
        return m

    def state(self) -> dict:
        return {"source": self.receiver.source, "dwells": self.dwells, "last": self.last} | self.config()

    def close(self) -> None:
        self.source.close()


def build(rt: ServiceRuntime, config) -> SdrService:
    return SdrService(rt, config)
