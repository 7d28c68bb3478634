"""The mount's state machine: validate, command the driver, report, and stop when in doubt.

States: IDLE (at rest, no tracking session), SLEWING, TRACKING (a commander's
tracking session, at rest between its moves), STOWED, FAULT (the driver
failed; a stop or home clears it once the driver answers).

Every command is validated before anything moves; a rejected command changes
nothing.  A tracking session belongs to one commander.  The watchdog stops the
dish when that commander goes silent for `watchdog_s` (wall clock, heartbeats
count) or its liveliness token disappears (a killed process).
"""

from __future__ import annotations

import itertools
import math
import logging
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

from mount_svc.drivers.base import DriverError, DriverPose, LinkDown, MountDriver
from mount_svc.safety import Rejected, check_axes, check_position, resolve_target, within_deadband
from services.bus import InlineWorker, Worker
from shared.physics import coords
from shared.config import Config
from shared.protocol.messages import Command, MountFaulted, MountGoto, MountState, Reply
from shared.protocol.states import MOUNT_TRANSITIONS, MountFault, MountStatus, check_transition
from shared.physics.mount_geometry import OutOfReach, geometry_of

log = logging.getLogger(__name__)
VERBS = ("goto", "stop", "stow", "home", "heartbeat")
NO_DRIVER = "driver not answering"


@dataclass
class Snapshot:
    state: str = "IDLE"
    reason: str = "started"
    fault: MountFault = MountFault.NONE
    commanded: tuple[float, float] = (0.0, 0.0)  # sky frame (X/Y)
    measured: tuple[float, float] = (0.0, 0.0)
    axes: tuple[float, float] | None = None       # the last encoder reading, in the mount's own axes
    arrived: bool = True
    cmd_id: int = 0
    commander: str = ""
    hw_t: float = 0.0


class MountCore:
    def __init__(self, driver: MountDriver, config: Config, publish: Callable[[MountState], None],
                 clock: Callable[[], float] = time.monotonic, motion: Worker | InlineWorker | None = None):
        self.driver = driver
        self.mount = config.mount
        self.site = config.site
        self.geometry = geometry_of(config.mount)
        self.publish = publish
        self.clock = clock
        self._lock = threading.RLock()
        # Command ids never repeat across restarts: they start at the wall clock in microseconds, so
        # a client waiting on an id the last instance gave cannot take a new instance's for it.
        self._ids = itertools.count(time.time_ns() // 1000)
        self._generation = 0  # bumped by stop: queued or running motions of older generations are void
        self._in_motion = False
        self._drifting = False  # the last motion moves on at its drift (a dwell on the move)
        self._last_report = -math.inf  # when the encoders were last read and published during a drift
        self.tracking = False
        self.last_heard = clock()
        self._commander_login = ""  # the login of the commander (snap.commander is its src)
        self._interrupted: tuple[str, str, str, str] | None = None  # (src, login, verb, by whom) of a stopped session
        # Motions run on their own worker so a stop reaches the driver mid-slew; an in-process
        # run passes an InlineWorker, which runs each motion before the command returns.
        self.motion = motion or Worker("mount-motion")
        self._azel_of: tuple[float, float] | None = None  # the reading _azel converts
        self._halt_unfinished: str | None = None  # a halt whose stop the driver did not take, to send again
        self._last_try = -1e9
        self._azel = (0.0, 90.0)
        self._commanded_axes: tuple[float, float] | None = None  # where the last motion was sent (wrap choice)
        try:
            pose = driver.read()
            self.snap = Snapshot(commanded=self._sky(pose), measured=self._sky(pose), axes=self._axes(pose),
                                 hw_t=pose.t)
        except DriverError as exc:
            self.snap = Snapshot(state="FAULT", reason=f"{NO_DRIVER}: {exc}", fault=MountFault.LINK)

    def _sky(self, pose: DriverPose) -> tuple[float, float]:
        x, y = self.geometry.to_sky(pose.axis1_deg, pose.axis2_deg)
        return float(x), float(y)

    @staticmethod
    def _axes(pose: DriverPose) -> tuple[float, float]:
        return pose.axis1_deg, pose.axis2_deg

    def _reading(self, pose: DriverPose) -> dict:
        """Snapshot changes of an encoder reading."""
        return dict(measured=self._sky(pose), axes=self._axes(pose), hw_t=pose.t)

    # --- reporting -----------------------------------------------------------------
    def _measured_azel(self, xy: tuple[float, float]) -> tuple[float, float]:
        # Most states of a move (commanded, SLEWING) repeat the last reading: convert each once.
        if self._azel_of != xy:
            az, el = coords.xy_to_azel(*xy)
            self._azel_of, self._azel = xy, (float(az), float(el))
        return self._azel

    def message(self) -> MountState:
        s = self.snap
        az, el = self._measured_azel(s.measured)
        return MountState(state=s.state, reason=s.reason, commanded_x_deg=s.commanded[0],
                          commanded_y_deg=s.commanded[1], measured_x_deg=s.measured[0],
                          measured_y_deg=s.measured[1], measured_az_deg=az, measured_el_deg=el,
                          arrived=s.arrived, cmd_id=s.cmd_id, commander=s.commander, hw_t=s.hw_t,
                          geometry=self.geometry.name, measured_axis1_deg=s.axes[0] if s.axes else None,
                          measured_axis2_deg=s.axes[1] if s.axes else None, fault=s.fault)

    def _set(self, **changes) -> None:
        with self._lock:
            state = check_transition(MOUNT_TRANSITIONS, self.snap.state, changes.get("state", self.snap.state))
            changes["state"] = state
            if state != MountStatus.FAULT:
                changes["fault"] = MountFault.NONE
            self.snap = replace(self.snap, **changes)
            msg = self.message()
        self.publish(msg)

    def state(self) -> dict:
        return self.message().to_body() | {"tracking": self.tracking}

    # --- commands (called on the service's command worker) ---------------------------
    def handle(self, verb: str, msg, sender: str, login: str = "") -> Reply:
        """One command: `sender` is the envelope's src (what the sender says), `login` the one its key
        is signed with (by/<login>, which a secured router vouches for); a tracking session is its
        commander's by both, so another login claiming the commander's src is not it."""
        if verb not in VERBS:
            return Reply(accepted=False, reason=f"unknown verb {verb!r}; known: {', '.join(VERBS)}")
        try:
            if verb == "goto":
                if not isinstance(msg, MountGoto):
                    raise Rejected("goto needs a mount.goto message")
                return self._goto(msg, sender, login)
            if not isinstance(msg, Command):
                raise Rejected(f"{verb} needs a command message")
            if verb == "heartbeat":
                return self._heartbeat(msg, sender, login)
            self._note_interruption(sender, login, verb)
            return getattr(self, f"_{verb}")(msg, sender)
        except Rejected as exc:
            return Reply(accepted=False, reason=str(exc), cmd_id=getattr(msg, "cmd_id", 0) or 0, data=exc.data)

    def _note_interruption(self, sender: str, login: str, verb: str) -> None:
        """A stop, stow or home.  From someone else while a session tracks (a person at Gpredict, the
        operator): remembered, so that the commander's next tracking goto is refused saying who stopped
        it, where before the session took the dish back at its next step as if nothing had happened.
        From the commander itself (a new session starts with one): forgotten."""
        if self.tracking and not self._is_commander(sender, login):
            self._interrupted = (self.snap.commander, self._commander_login, verb, sender)
        elif self._interrupted is not None and (sender, login) == self._interrupted[:2]:
            self._interrupted = None

    def _is_commander(self, sender: str, login: str) -> bool:
        return sender == self.snap.commander and login == self._commander_login

    def _heard(self, sender: str, login: str) -> None:
        if self._is_commander(sender, login):
            self.last_heard = self.clock()

    def _goto(self, cmd: MountGoto, sender: str, login: str = "") -> Reply:
        x, y = resolve_target(cmd)
        with self._lock:
            # The cable wrap's turn: the one the goto asks for (a pass planned on one turn), else the
            # one nearest where the dish is or was last sent.
            near = (cmd.near_az_deg, math.nan) if cmd.near_az_deg is not None else self._commanded_axes or self.snap.axes
            axes = check_position(x, y, self.geometry, self.site, near=near)
            if self.snap.state == "FAULT":
                raise Rejected(f"mount is in FAULT ({self.snap.reason}); send stop or home to clear it",
                               MountFaulted(fault=self.snap.fault))
            if cmd.track and self._interrupted is not None and (sender, login) == self._interrupted[:2]:
                _, _, verb, who = self._interrupted
                raise Rejected(f"the tracking session was stopped by {who} ({verb} from {who}); "
                               "a new session starts with a stop")
            if self.tracking and not self._is_commander(sender, login):
                raise Rejected(f"mount is tracking for {self.snap.commander} (login {self._commander_login or '-'});"
                               f" a goto from {sender} (login {login or '-'}) is refused: stop that session first")
            cmd_id = next(self._ids)
            self._heard(sender, login)
            self._commander_login = login
            if cmd.track:
                if not self.tracking:
                    log.info("mount tracking for %s", sender)
                self.tracking = True
                self.last_heard = self.clock()
            final = "TRACKING" if cmd.track else "IDLE"
            drift = self._drift(x, y, axes, cmd)
            if (drift is None and not self._drifting and not self._in_motion
                    and within_deadband(x, y, *self.snap.commanded, self.mount.deadband_deg)):
                # No drive chatter: report arrival without moving.
                self._set(state=final, reason="within deadband", arrived=True, cmd_id=cmd_id, commander=sender)
                return Reply(accepted=True, reason="within deadband", cmd_id=cmd_id)
            self._set(commanded=(x, y), commander=sender)
            self._queue_motion(cmd_id, axes, final, "goto", drift)
        return Reply(accepted=True, cmd_id=cmd_id)

    def _drift(self, x: float, y: float, axes: tuple[float, float], cmd: MountGoto) -> tuple[float, float] | None:
        """The axes' rates (deg/s) that follow the goto's sky rate from where it arrives, where it
        asks for one and the driver can follow it; None where the direction a second on would be out
        of reach (the dish then holds there)."""
        if cmd.rate_x_deg_s is None or not getattr(self.driver, "follows_drift", False):
            return None
        try:
            ahead = self.geometry.to_axes(x + cmd.rate_x_deg_s, y + cmd.rate_y_deg_s, axes)
        except OutOfReach:
            return None
        return ahead[0] - axes[0], ahead[1] - axes[1]

    def _queue_motion(self, cmd_id: int, axes: tuple[float, float], final: str, why: str,
                      drift: tuple[float, float] | None = None) -> None:
        gen = self._generation
        self._commanded_axes = axes
        self.motion.submit(lambda: self._run_motion(gen, cmd_id, axes, final, why, drift))

    def _run_motion(self, gen: int, cmd_id: int, axes: tuple[float, float], final: str, why: str,
                    drift: tuple[float, float] | None = None) -> None:
        with self._lock:
            if gen != self._generation or self.snap.state == MountStatus.FAULT:
                return  # voided by a stop while queued, or by a fault since (a stop or home clears it)
            self._in_motion = True
            self._set(state="SLEWING", reason=why, arrived=False, cmd_id=cmd_id)
        try:
            if why == "home":
                pose = self.driver.home() or self.driver.goto(*axes, *self.mount.axis_rates)
            elif drift is not None:
                pose = self.driver.goto(*axes, *self.mount.axis_rates, drift)
            else:
                pose = self.driver.goto(*axes, *self.mount.axis_rates)
        except DriverError as exc:
            with self._lock:
                self._in_motion = False
                self.tracking = False
                self._commanded_axes = None
            # A link that went down is asked again each second (and the mount leaves FAULT when it
            # answers); a rotator that refused or faulted waits for a stop or home from a person.
            link = isinstance(exc, LinkDown)
            self._set(state="FAULT", reason=f"{NO_DRIVER}: {exc}" if link else str(exc), arrived=False,
                      fault=MountFault.LINK if link else MountFault.HARDWARE)
            return
        with self._lock:
            self._in_motion = False
            stale = gen != self._generation or pose.stopped
            self._drifting = drift is not None and not stale
            self._last_report = self.clock()
        if stale:
            self._set(state="IDLE", reason=self.snap.reason if gen != self._generation else "stopped",
                      commanded=self._sky(pose), arrived=False, **self._reading(pose))
        else:
            self._set(state=final, reason=f"{why} arrived", arrived=True, **self._reading(pose))

    def _stop(self, cmd: Command, sender: str, reason: str | None = None) -> Reply:
        self.halt(reason or f"stop from {sender}" + (f": {cmd.reason}" if cmd.reason else ""))
        return Reply(accepted=True, reason=self.snap.reason)

    def halt(self, reason: str) -> None:
        """Stop now: void queued motions, cut the running one, end the tracking session."""
        log.info("mount halting: %s", reason)
        with self._lock:
            self._generation += 1
            self.tracking = False
            moving = self._in_motion
        try:
            self.driver.stop()
            pose = None if moving else self.driver.read()
        except DriverError as exc:
            # The stop did not get through (the driver's link is down or congested): the watchdog
            # sends it again each second until it does, and only then leaves FAULT.
            self._halt_unfinished, self._last_try = reason, self.clock()
            self._set(state="FAULT", reason=f"{reason}; driver: {exc}", commander="", fault=MountFault.HALT)
            return
        self._halt_unfinished = None
        self._drifting = False  # the driver's stop ended any drift
        # A fresh command id tells anyone waiting on a voided motion that it will never arrive.
        changes = dict(state="IDLE", reason=reason, commander="", arrived=False, cmd_id=next(self._ids))
        if pose is not None:
            changes.update(commanded=self._sky(pose), **self._reading(pose))
        self._commanded_axes = None
        log.info("mount halted: %s", reason)
        self._set(**changes)

    def _stow(self, cmd: Command, sender: str) -> Reply:
        return self._park(sender, self.mount.stow_axes, "STOWED", "stow")

    def _home(self, cmd: Command, sender: str) -> Reply:
        # The driver's own homing finds the axes' zero (the sim runs the paper's zenith calibration);
        # a driver whose hardware homes itself is driven to that zero instead (the zenith of an
        # X-over-Y mount, north on the horizon for an Az/El one, where Hamlib rotators start).
        return self._park(sender, (0.0, 0.0), "IDLE", "home")

    def _park(self, sender: str, axes: tuple[float, float], final: str, why: str) -> Reply:
        check_axes(axes, self.geometry)
        self.halt(f"{why} from {sender}")
        if self.snap.state == "FAULT":
            raise Rejected(f"{why} failed: {self.snap.reason}")
        with self._lock:
            cmd_id = next(self._ids)
            x, y = self.geometry.to_sky(*axes)
            self._set(commanded=(float(x), float(y)))
            self._queue_motion(cmd_id, axes, final, why)
        return Reply(accepted=True, cmd_id=cmd_id)

    def _heartbeat(self, cmd: Command, sender: str, login: str = "") -> Reply:
        self._heard(sender, login)
        return Reply(accepted=True, reason="tracking" if self.tracking else "not tracking")

    # --- watchdog ------------------------------------------------------------------------
    def watchdog_check(self) -> None:
        if self.snap.state == "FAULT" and self._retry_due():
            if self.snap.fault is MountFault.LINK:
                self._reconnect()
            elif self._halt_unfinished is not None:
                self.halt(self._halt_unfinished)
        if self.tracking and self.clock() - self.last_heard > self.mount.watchdog_s:
            self.halt(f"watchdog: commander {self.snap.commander} silent for more than "
                      f"{self.mount.watchdog_s:g} s")

    def report_drift(self) -> None:
        """While the dish moves on at a goto's rate (a dwell on the move), read its encoders and
        publish them every [mount] drift_report_s, so that its telemetry (the viewer, `beamlock
        rotctld`'s p, a sky that follows the mount) moves with it between commands, as it does
        through a slew.  Called by the service's ticker; a reading that a command overtook is dropped."""
        with self._lock:
            if not self._drifting or self._in_motion or self.clock() - self._last_report < self.mount.drift_report_s:
                return
            gen, self._last_report = self._generation, self.clock()
        try:
            pose = self.driver.read()
        except DriverError:
            return  # the next command meets the driver's trouble and says why
        with self._lock:
            if gen == self._generation and self._drifting and not self._in_motion:
                self._set(**self._reading(pose))

    def _retry_due(self) -> bool:
        """At most one try a second at reaching a driver that did not answer."""
        now = self.clock()
        if now - self._last_try < 1.0:
            return False
        self._last_try = now
        return True

    def _reconnect(self) -> None:
        """The hardware was not there at start (services start in any order): keep asking."""
        try:
            pose = self.driver.read()
        except DriverError:
            return
        self._set(state="IDLE", reason="driver connected", commanded=self._sky(pose), **self._reading(pose))

    def commander_gone(self, who: str) -> None:
        if self.tracking and who == self.snap.commander:
            self.halt(f"watchdog: commander {who} left the bus")

    def close(self) -> None:
        self.motion.close()
        self.driver.close()

