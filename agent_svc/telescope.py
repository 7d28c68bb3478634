"""The session's telescope over the bus: mount commands, SDR dwells, the ephemeris,
and (in simulation) the truth.  Waits on "arrived" and "measured" events, never sleeps."""

from __future__ import annotations

import threading

from agent_svc.session import Arrival, Ephemeris, Measurement, TrackingStopped
from services.bus import Bus, BusError, Worker
from shared.messages import (DwellRequest, MountGoto, Command, MountState, Position, PositionQuery,
                             Reply, SnrMeasurement, Truth, TruthQuery)


class BusTelescope:
    def __init__(self, bus: Bus, target: dict, site: dict, arrival_timeout_s: float = 3600.0,
                 heartbeat_s: float = 1.0):
        self.bus = bus
        self.k = bus.keys
        self.target = target
        self.site = site
        self.timeout = arrival_timeout_s
        self._cond = threading.Condition()
        self._states: dict[int, MountState] = {}
        self._latest: MountState | None = None
        self._sim_truth = True
        self._worker = Worker("agent-mount-state")
        self._sub = bus.subscribe(self.k.tm("mount", "state"), self._on_state, self._worker)
        self._hb_stop = threading.Event()
        self._hb = threading.Thread(target=self._heartbeat, args=(heartbeat_s,), daemon=True)
        self._hb.start()

    def _on_state(self, key, env, st: MountState) -> None:
        with self._cond:
            self._latest = st
            if st.cmd_id:
                self._states[st.cmd_id] = st
                if len(self._states) > 64:
                    self._states.pop(min(self._states))
            self._cond.notify_all()

    def _heartbeat(self, period: float) -> None:
        while not self._hb_stop.wait(period):
            try:
                self.bus.request(self.k.cmd("mount", "heartbeat"), Command(commander=self.bus.src), timeout=2.0)
            except BusError:
                pass

    def _command(self, verb: str, msg) -> Reply:
        try:
            reply = self.bus.request(self.k.cmd("mount", verb), msg, timeout=10.0)
        except BusError as exc:
            raise TrackingStopped(f"mount {verb}: {exc}") from None
        if not isinstance(reply, Reply) or not reply.accepted:
            raise TrackingStopped(f"mount rejected {verb}: {getattr(reply, 'reason', reply)}")
        return reply

    def _wait_arrival(self, cmd_id: int) -> MountState:
        def done():
            st = self._states.get(cmd_id)
            if st is None and self._latest is not None and self._latest.cmd_id > cmd_id:
                return self._latest  # superseded (e.g. a stop) before we saw ours
            return st if st is not None and (st.arrived or st.state in ("IDLE", "FAULT")) else None

        with self._cond:
            if not self._cond.wait_for(lambda: done() is not None, timeout=self.timeout):
                raise TrackingStopped(f"mount did not report arrival of command {cmd_id}")
            st = done()
        if not st.arrived or st.cmd_id != cmd_id:
            raise TrackingStopped(f"mount stopped: {st.state} ({st.reason})")
        return st

    def goto(self, x_deg: float, y_deg: float) -> Arrival:
        reply = self._command("goto", MountGoto(commander=self.bus.src, x_deg=x_deg, y_deg=y_deg, track=True))
        st = self._wait_arrival(reply.cmd_id)
        return Arrival(st.measured_x_deg, st.measured_y_deg, st.hw_t)

    def stow(self) -> None:
        reply = self._command("stow", Command(commander=self.bus.src, reason="target below limit"))
        self._wait_arrival(reply.cmd_id)

    def stop_mount(self, reason: str) -> None:
        try:
            self.bus.request(self.k.cmd("mount", "stop"), Command(commander=self.bus.src, reason=reason),
                             timeout=5.0)
        except BusError:
            pass

    def dwell(self, duration_s: float, label: str) -> Measurement:
        try:
            m = self.bus.request(self.k.cmd("sdr", "dwell"), DwellRequest(duration_s=duration_s, label=label),
                                 timeout=max(30.0, 3 * duration_s))
        except BusError as exc:
            raise TrackingStopped(f"sdr dwell: {exc}") from None
        if not isinstance(m, SnrMeasurement):
            raise TrackingStopped(f"sdr rejected the dwell: {getattr(m, 'reason', m)}")
        return Measurement(m.snr_linear, m.snr_db, m.t_start, m.t_end)

    def ephemeris(self, t: float) -> Ephemeris:
        try:
            p = self.bus.request(self.k.query("ephemeris", "position"),
                                 PositionQuery(target=self.target, times=[t], site=self.site), timeout=30.0)
        except BusError as exc:
            raise TrackingStopped(f"ephemeris: {exc}") from None
        if not isinstance(p, Position):
            raise TrackingStopped(f"ephemeris rejected the query: {getattr(p, 'reason', p)}")
        return Ephemeris(p.x_deg[0], p.y_deg[0], p.el_deg[0], p.above_limit[0])

    def truth(self, t: float):
        if not self._sim_truth:
            return None
        try:
            tr = self.bus.request(self.k.query("sim", "truth"), TruthQuery(t=t), timeout=2.0)
        except BusError:
            self._sim_truth = False  # no simulator: a real sky has no truth to ask
            return None
        if not isinstance(tr, Truth):
            return None
        return tr.target_x_deg, tr.target_y_deg, tr.error_deg

    def close(self) -> None:
        self._hb_stop.set()
        self._sub.undeclare()
        self._worker.close()
