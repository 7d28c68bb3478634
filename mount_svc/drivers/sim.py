"""The sim driver: talks to sim_svc's mount hardware link the way a real driver talks to servo boards."""

from __future__ import annotations

from mount_svc.drivers.base import DriverError, DriverPose, LinkDown
from services.bus import Bus, BusError
from shared.protocol.messages import HwGoto, HwPose, Reply


# A stop or read waits longer than a Zenoh lease (2 s): when a commander's link is cut, the router
# may hold traffic until it drops that commander's session, and a stop must still get through.
LINK_TIMEOUT_S = 5.0


class SimMountDriver:
    def __init__(self, bus: Bus, timeout_s: float = 3600.0):
        self.bus = bus
        self.keys = bus.keys
        self.timeout_s = timeout_s

    def _call(self, verb: str, msg=None, timeout: float = 10.0) -> HwPose | None:
        try:
            out = self.bus.request(self.keys.hw("mount", verb), msg, timeout=timeout)
        except BusError as exc:
            raise LinkDown(f"sim mount link: {exc}") from None
        if isinstance(out, Reply) and not out.accepted:
            raise DriverError(f"sim mount link rejected {verb}: {out.reason}")
        return out if isinstance(out, HwPose) else None

    follows_drift = True  # the simulated axes move on at a goto's drift (sim_svc/world.py)

    def goto(self, axis1_deg, axis2_deg, rate1_deg_s, rate2_deg_s, drift=None) -> DriverPose:
        d1, d2 = drift or (0.0, 0.0)
        p = self._call("goto", HwGoto(axis1_deg=axis1_deg, axis2_deg=axis2_deg, rate1_deg_s=rate1_deg_s,
                                      rate2_deg_s=rate2_deg_s, drift1_deg_s=d1, drift2_deg_s=d2),
                       timeout=self.timeout_s)
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg, p.stopped)

    def stop(self) -> None:
        self._call("stop", timeout=LINK_TIMEOUT_S)

    def read(self) -> DriverPose:
        p = self._call("read", timeout=LINK_TIMEOUT_S)
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg)

    def home(self) -> DriverPose | None:
        # The simulated mount runs the paper's zenith calibration (sim_svc/homing.py).
        p = self._call("home", timeout=self.timeout_s)
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg, p.stopped)

    def close(self) -> None:
        pass
