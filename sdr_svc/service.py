"""sdr_svc on the bus: dwell requests answered with the SNR; the SNR stream."""

from __future__ import annotations

from sdr_svc.estimator import SnrEstimator
from sdr_svc.line_mode import LineMode
from sdr_svc.recording import IqRecorder, RecordingError
from sdr_svc.sources import SourceError, describe, make_source
from services.runtime import ServiceRuntime
from shared.config import to_dict
from shared.protocol.messages import DwellRequest, IqRecord, Reply, SnrMeasurement


class SdrService:
    def __init__(self, rt: ServiceRuntime, config):
        self.rt = rt
        self.receiver = config.receiver
        self.source = make_source(config.receiver.source, rt, config.receiver)
        self.recorder = IqRecorder(config.receiver, describe(config.receiver.source, config.receiver))
        r = config.receiver
        self.estimator = SnrEstimator(r.carrier_bin, r.search_bins, r.floor_dwells, r.flagging)
        self.line = LineMode(config) if r.mode == "hi" else None  # the hydrogen line's SNR, not a carrier's
        self.dwells = 0
        self.last: dict = {}
        rt.bus.serve_verbs("sdr", {"dwell": lambda env, msg: self.on_dwell(msg), "reset": lambda env, msg: self.reset(),
                                   "record": lambda env, msg: self.record(msg),
                                   "record_stop": lambda env, msg: Reply(accepted=True, reason=self.recorder.stop())},
                           rt.worker)

    def reset(self) -> Reply:
        """A new session: forget the averaged noise floor of the last one, end the last one's
        recording, and play a recording (source sigmf) from its start."""
        self.estimator.reset()
        getattr(self.line, "reset", lambda: None)()
        self.recorder.stop()
        getattr(self.source, "reset", lambda: None)()
        return Reply(accepted=True, reason="noise floor reset")

    def record(self, msg: IqRecord) -> Reply:
        ok, reason, data = self.recorder.start(msg.directory, msg.session_id, msg.check_only)
        return Reply(accepted=ok, reason=reason, data=data)

    def config(self) -> dict:
        return {"receiver": to_dict(self.receiver)}

    def on_dwell(self, req: DwellRequest):
        try:
            cap = self.source.capture(req.duration_s)
        except SourceError as exc:
            return Reply(accepted=False, reason=str(exc), cmd_id=req.dwell_id)
        est = (self.line(cap, req, req.dwell_id or self.dwells + 1) if self.line
               else self.estimator(cap.iq, cap.carrier_bin))
        self.dwells += 1
        m = SnrMeasurement(dwell_id=req.dwell_id or self.dwells, label=req.label, t_start=cap.t_start,
                           t_end=cap.t_end, snr_db=est.snr_db, snr_linear=est.snr_linear,
                           carrier_power=est.carrier_power, noise_power=est.noise_power,
                           n_samples=int(cap.iq.size), flagged=getattr(est, "flagged", 0.0),
                           flagged_bins=getattr(est, "flagged_bins", 0), quality=getattr(est, "quality", 1.0))
        try:
            self.recorder.add(cap, req.label, self._annotation(req, m, cap))
        except RecordingError as exc:  # asked to record, it cannot: the session must not go on unrecorded
            return Reply(accepted=False, reason=f"IQ recording failed: {exc}", cmd_id=req.dwell_id)
        self.rt.bus.publish(self.rt.keys.tm("sdr", "snr"), m, t=cap.t_end)
        self.last = {"snr_db": est.snr_db, "t_end": cap.t_end}
        return m

    @staticmethod
    def _annotation(req: DwellRequest, m: SnrMeasurement, cap) -> dict:
        """A recorded dwell's beamlock: keys (docs/OPERATIONS.md, Recording IQ)."""
        return {"dwell_id": m.dwell_id, "duration_s": req.duration_s, "t_start": cap.t_start, "t_end": cap.t_end,
                "carrier_bin": int(cap.carrier_bin), "snr_db": m.snr_db, "snr_linear": m.snr_linear,
                "noise_power": m.noise_power, "flagged": m.flagged, "flagged_bins": m.flagged_bins,
                "quality": m.quality, "commanded_x_deg": req.commanded_x_deg,
                "commanded_y_deg": req.commanded_y_deg, "measured_x_deg": req.measured_x_deg,
                "measured_y_deg": req.measured_y_deg}

    def state(self) -> dict:
        # device: "ok", or the one line of why the receiver gives no samples (the agent refuses a start on it).
        device = getattr(self.source, "status", lambda: "ok")()
        return {"source": self.receiver.source, "device": device, "dwells": self.dwells, "last": self.last,
                "recording": self.recorder.state()} | self.config()

    def close(self) -> None:
        self.recorder.stop()
        self.source.close()


def build(rt: ServiceRuntime, config) -> SdrService:
    return SdrService(rt, config)
