"""The session's telescope over the bus: mount commands, SDR dwells, the ephemeris,
and (in simulation) the truth.  Waits on "arrived" and "measured" events; sleeps only to back
off while a lost service comes back."""

from __future__ import annotations

import itertools
import logging
import threading
import time

from agent_svc.session import (AimUnreachable, Arrival, Ephemeris, Measurement, ServiceLost, StepInterrupted,
                               TrackingStopped)
from services.bus import Bus, BusError, Worker
from shared.protocol.messages import (Command, DwellRequest, MountFaulted, MountGoto, MountState, Position,
                                      PositionQuery, Reply, SnrMeasurement, Truth, TruthQuery, Unreachable)

log = logging.getLogger(__name__)


STATE_POLL_S = 1.0       # with no mount telemetry for this long during a move, ask the mount's state
OUTAGE_BUDGET_S = 30.0   # how long a session waits for a lost service to come back before it ends in ERROR
RETRY_S = (0.1, 0.2, 0.5, 1.0)  # back-off between tries while a service is away


class _Outage(Exception):
    """A service did not answer, or left, or the mount halted on its watchdog: worth waiting out."""


class BusTelescope:
    """Every request that can fail is tried again, within OUTAGE_BUDGET_S, while its service is away
    (restarting, or a link is down); once it answers again the step in progress is abandoned
    (StepInterrupted: the session redoes it and counts it lost), and past the budget the session
    ends in ERROR (ServiceLost), saying what it waited for and how long."""

    def __init__(self, bus: Bus, target: dict, site: dict, arrival_timeout_s: float = 3600.0,
                 heartbeat_s: float = 1.0, stop_event: threading.Event | None = None,
                 outage_budget_s: float = OUTAGE_BUDGET_S):
        self.bus = bus
        self.k = bus.keys
        self.target = target
        self.site = site
        self.timeout = arrival_timeout_s
        self.stop_event = stop_event or threading.Event()
        self.outage_budget_s = outage_budget_s
        self.outages: list[dict] = []  # {"what", "wall_s"} of each outage waited out
        self._cond = threading.Condition()
        self._states: dict[int, MountState] = {}  # the mount's reports, as its state queryable gave them
        self._latest: MountState | None = None
        # Telemetry is a hint, not a report: anyone who may publish on mount/tm/state can say anything
        # there (one forged IDLE with a huge cmd_id ended sessions), so each one wakes the wait, which
        # asks the state of the mount that answered the session's commands (its replier id, which the
        # network states) and takes that.
        self._hints = 0
        self._pending: list[tuple[str, MountState]] = []  # the hints since the mount was last asked (at most 64)
        self._mount_id: str | None = None  # the replier id of the mount's last answer to a command
        self.ignored_reports = 0  # telemetry the mount's own state contradicted
        self._mount_left = 0  # bumped when a mount's liveliness token goes (it was killed or cut off)
        self._sim_truth = True
        self._pointing: dict = {}  # the last goto and its arrival, sent with each dwell
        self._worker = Worker("agent-mount-state")
        self._sub = bus.subscribe(self.k.tm("mount", "state"), self._on_state, self._worker)
        self._alive = bus.watch_liveliness(self.k.alive_all(), self._on_alive, self._worker, history=False)
        self._hb_stop = threading.Event()
        self._hb = threading.Thread(target=self._heartbeat, args=(heartbeat_s,), daemon=True)
        self._hb.start()

    def _on_state(self, key, env, st: MountState) -> None:
        with self._cond:
            self._hints += 1
            self._pending = (self._pending + [(getattr(env, "src", "?"), st)])[-64:]
            self._cond.notify_all()

    def _check_hints(self, pending: list[tuple[str, MountState]], trusted: MountState) -> None:
        """Each hint that came before the mount was asked (pending) and claimed a command the mount
        has not given, or a later state of this one than the mount's own, was not the mount's: counted,
        and logged (the first, then every 100th).  Hints that came while it was asked wait for the next."""
        for src, hint in pending:
            forged = hint.cmd_id > trusted.cmd_id or (
                hint.cmd_id == trusted.cmd_id and (hint.state, hint.arrived) != (trusted.state, trusted.arrived)
                and hint.hw_t > trusted.hw_t)
            if not forged:
                continue
            self.ignored_reports += 1
            if self.ignored_reports % 100 == 1:
                log.warning("ignored a mount report from %s (%s, cmd %d) that the mount's own state (%s, cmd %d) "
                            "contradicts; %d so far", src, hint.state, hint.cmd_id, trusted.state, trusted.cmd_id,
                            self.ignored_reports)

    def _on_state_locked(self, st: MountState) -> None:
        if self._latest is not None and st.cmd_id < self._latest.cmd_id:
            return  # an older report (a poll answered after newer telemetry)
        self._latest = st
        if st.cmd_id:
            self._states[st.cmd_id] = st
            if len(self._states) > 64:
                self._states.pop(min(self._states))
        self._cond.notify_all()

    def _poll_mount(self) -> MountState | None:
        """The mount's current report, from its state queryable (from the mount that answered the
        session's commands, where one has); None if it does not answer."""
        try:
            st = self.bus.request(self.k.state("mount"), timeout=STATE_POLL_S, replier=self._mount_id)
        except BusError as exc:
            log.info("mount state poll: %s", exc)
            return None
        try:
            return MountState.from_state(st.state)
        except (TypeError, ValueError) as exc:
            log.warning("mount state poll: unreadable state (%s)", exc)
            return None

    def _on_alive(self, parts, alive: bool) -> None:
        if parts.service == "mount" and not alive:
            with self._cond:
                self._mount_left += 1
                self._cond.notify_all()

    def _heartbeat(self, period: float) -> None:
        while not self._hb_stop.wait(period):
            try:
                self.bus.request(self.k.cmd("mount", "heartbeat"), Command(commander=self.bus.src), timeout=2.0)
            except BusError:
                pass

    # --- outages ---------------------------------------------------------------------------
    def _call(self, what: str, fn):
        """fn(), waiting out an outage of its service (see the class); a refusal is not an outage."""
        try:
            return fn()
        except (BusError, _Outage) as exc:
            first = exc
        t0 = time.monotonic()
        log.warning("%s: %s; waiting up to %g s for it to come back", what, first, self.outage_budget_s)
        for attempt in itertools.count():
            waited = time.monotonic() - t0
            if waited > self.outage_budget_s:
                raise ServiceLost(f"{what}: no answer for {waited:.1f} s, more than the session's "
                                  f"{self.outage_budget_s:g} s budget (first: {first})")
            if self.stop_event.wait(RETRY_S[min(attempt, len(RETRY_S) - 1)]):
                raise TrackingStopped("stopped by command")
            try:
                fn()
            except (BusError, _Outage):
                continue
            waited = time.monotonic() - t0
            self.outages.append({"what": what, "wall_s": round(waited, 3)})
            log.warning("%s: back after %.1f s; redoing the step", what, waited)
            raise StepInterrupted(f"{what} was away for {waited:.1f} s")

    # --- mount -----------------------------------------------------------------------------
    def _command(self, verb: str, msg) -> Reply:
        reply, who = self.bus.ask(self.k.cmd("mount", verb), msg, timeout=10.0)
        if isinstance(reply, Reply) and reply.accepted:
            self._mount_id = who
        if not isinstance(reply, Reply) or not reply.accepted:
            reason = getattr(reply, "reason", reply)
            if isinstance(getattr(reply, "data", None), MountFaulted):  # its driver may be back in a moment: wait it out
                raise _Outage(f"mount rejected {verb}: {reason}")
            if isinstance(getattr(reply, "data", None), Unreachable):  # the session waits for the target
                raise AimUnreachable(f"mount rejected {verb}: {reason}")
            raise TrackingStopped(f"mount rejected {verb}: {reason}")
        return reply

    def _wait_arrival(self, cmd_id: int, left: int, hints: int) -> MountState:
        """The mount's report that ends command cmd_id; `hints`: the telemetry count when it was sent,
        so that telemetry which came before this wait began (a quick arrival) is asked about at once."""
        def done():
            st = self._states.get(cmd_id)
            if st is not None and (st.arrived or st.state in ("IDLE", "FAULT")):
                return st
            if self._latest is not None and self._latest.cmd_id > cmd_id:
                # Superseded (a stop, a watchdog halt) before we saw ours end: also when we had seen
                # it start (SLEWING) and the halt's own report was lost on a cut link.
                return self._latest
            return None

        deadline = time.monotonic() + self.timeout
        with self._cond:
            seen = hints
            # A stop ends the wait too (the session's end then stops the mount): a long slew, or a
            # link that went with no word, would otherwise hold the session until the timeout.
            while done() is None and self._mount_left == left and not self.stop_event.is_set():
                # Telemetry came (a hint), or no word for a while (telemetry may be lost on a cut link):
                # ask the mount's state, from the mount, and take that as its report.
                self._cond.wait_for(lambda: self._hints != seen or self._mount_left != left
                                    or self.stop_event.is_set(), timeout=STATE_POLL_S)
                seen, asked = self._hints, self._pending
                self._pending = []
                if self._mount_left != left or self.stop_event.is_set():
                    break
                if time.monotonic() > deadline:
                    raise TrackingStopped(f"mount did not report arrival of command {cmd_id} within "
                                          f"{self.timeout:g} s")
                self._cond.release()
                try:
                    polled = self._poll_mount()
                finally:
                    self._cond.acquire()
                if polled is not None:
                    log.debug("mount state poll during command %d: %s cmd %d (%s)", cmd_id, polled.state,
                             polled.cmd_id, polled.reason)
                    self._on_state_locked(polled)
                    self._check_hints(asked, polled)
            if done() is None:
                if self.stop_event.is_set():
                    raise TrackingStopped("stopped by command")
                raise _Outage(f"the mount left the bus during command {cmd_id}")
            st = done()
        if not st.arrived or st.cmd_id != cmd_id:
            if "watchdog" in st.reason:  # it lost us (a cut link, a restarted router): take it up again
                raise _Outage(f"the mount halted on its watchdog ({st.reason})")
            raise TrackingStopped(f"mount stopped: {st.state} ({st.reason})")
        return st

    def _move(self, verb: str, msg) -> MountState:
        left, hints = self._mount_left, self._hints
        return self._wait_arrival(self._command(verb, msg).cmd_id, left, hints)

    def goto(self, x_deg: float, y_deg: float, rate: tuple[float, float] | None = None,
             near_az_deg: float | None = None) -> Arrival:
        msg = MountGoto(commander=self.bus.src, x_deg=x_deg, y_deg=y_deg, track=True, near_az_deg=near_az_deg,
                        rate_x_deg_s=rate[0] if rate else None, rate_y_deg_s=rate[1] if rate else None)
        st = self._call("mount goto", lambda: self._move("goto", msg))
        self._pointing = dict(commanded_x_deg=x_deg, commanded_y_deg=y_deg, measured_x_deg=st.measured_x_deg,
                              measured_y_deg=st.measured_y_deg)
        return Arrival.of(st)

    def stow(self) -> None:
        self._call("mount stow", lambda: self._move("stow", Command(commander=self.bus.src,
                                                                    reason="target below limit")))

    def stop_mount(self, reason: str) -> None:
        try:
            self.bus.request(self.k.cmd("mount", "stop"), Command(commander=self.bus.src, reason=reason),
                             timeout=5.0)
        except BusError:
            pass

    # --- receiver, ephemeris, truth ------------------------------------------------------------
    def _dwell_once(self, duration_s: float, label: str) -> SnrMeasurement:
        m = self.bus.request(self.k.cmd("sdr", "dwell"), DwellRequest(duration_s=duration_s, label=label,
                                                                      **self._pointing),
                             timeout=max(30.0, 3 * duration_s))
        if not isinstance(m, SnrMeasurement):
            raise TrackingStopped(f"sdr rejected the dwell: {getattr(m, 'reason', m)}")
        return m

    def dwell(self, duration_s: float, label: str) -> Measurement:
        m = self._call("sdr dwell", lambda: self._dwell_once(duration_s, label))
        return Measurement(m.snr_linear, m.snr_db, m.t_start, m.t_end, m.quality)

    def _position_once(self, t: float) -> Position:
        p = self.bus.request(self.k.query("ephemeris", "position"),
                             PositionQuery(target=self.target, times=[t], site=self.site), timeout=30.0)
        if not isinstance(p, Position):
            raise TrackingStopped(f"ephemeris rejected the query: {getattr(p, 'reason', p)}")
        return p

    def ephemeris(self, t: float) -> Ephemeris:
        p = self._call("ephemeris", lambda: self._position_once(t))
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
        self._alive.undeclare()
        self._worker.close()
