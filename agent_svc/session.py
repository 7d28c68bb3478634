"""The tracking session (DESIGN section 4): park, acquire, scan three points, aim, record.

The loop talks to the telescope through the small :class:`Telescope` interface:
over the bus in agent_svc (agent_svc/telescope.py), or directly to a simulated
world for in-process evaluation.  It never sleeps: each call returns when the
hardware reports the move arrived or the dwell measured.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from agent_svc.frame import EphemerisFrame, SkyFrame
from agent_svc.lead import ITERATIONS, MoveLead
from agent_svc.policies import Dwell, Policy, ScanPlan, StepInput
from agent_svc.policies.base import SCAN_POINTS
from agent_svc.step import StepLayout, first_lead_s, paper_step_s, reaims
from agent_svc.reach import next_in_reach
from agent_svc.wrap import WrapPlan
from shared.physics import beam, coords
from shared.physics.mount_geometry import geometry_of
from shared.protocol.messages import AgentStep
from shared.physics.metrics import error_stats, loss_db, mean_db, on_source_efficiency
from shared.scenario import Scenario
from shared.protocol.states import SESSION_TRANSITIONS, SessionPhase, check_transition

RATE_BASELINE_S = 60.0  # the ephemeris' rate of motion is taken over this span
CLOCK_SLACK_S = 1.0     # a dwell starting this much before the session's time: the clock went back (hosts
                        # in sync differ by milliseconds; a reloaded simulator goes back by hours)


class TrackingStopped(RuntimeError):
    """The session was stopped (by command, by the mount, or by a rejected move)."""


class ServiceLost(TrackingStopped):
    """A service the session needs stayed away longer than the session's outage budget."""


class StepInterrupted(Exception):
    """A service was away during the step and is back: the step's dwells are stale, so the session
    abandons the step (it counts as lost; nothing partial is recorded) and does it again."""


class AimUnreachable(TrackingStopped):
    """The mount refused a move as out of its reach (the elevation mask, a limit, the keyhole): the
    session waits (WAIT) and tries again, it does not end."""


class PolicyFault(TrackingStopped):
    """The policy asked for something a step cannot do; the session ends in ERROR, the dish where it is."""


class WorldDisturbed(TrackingStopped):
    """Something outside the session changed its world (the clock went back: the simulator was
    reloaded under it); its figures would be about two worlds, so it ends in ERROR, never DONE."""


@dataclass(frozen=True)
class Arrival:
    x_deg: float  # encoder readings on arrival
    y_deg: float
    t: float
    axes: tuple[float, float] | None = None  # the same in the mount's own axes (an azimuth on its cable wrap)

    @classmethod
    def of(cls, st) -> "Arrival":
        """The arrival a mount.state reports."""
        axes = None if st.measured_axis1_deg is None else (st.measured_axis1_deg, st.measured_axis2_deg)
        return cls(st.measured_x_deg, st.measured_y_deg, st.hw_t, axes)


@dataclass(frozen=True)
class Measurement:
    snr_linear: float
    snr_db: float
    t_start: float
    t_end: float
    quality: float = 1.0  # the receiver's RFI flags' verdict (sdr.snr quality): 1 clean, 0 unusable


@dataclass(frozen=True)
class Ephemeris:
    x_deg: float
    y_deg: float
    el_deg: float
    above_limit: bool


class Telescope(Protocol):
    def goto(self, x_deg: float, y_deg: float, rate: tuple[float, float] | None = None,
             near_az_deg: float | None = None) -> Arrival:
        """Go to X/Y; with `rate` (deg/s), follow the sky at that rate after arriving (a dwell on the
        move); with `near_az_deg`, on the Az/El cable wrap's turn nearest that azimuth."""
    def dwell(self, duration_s: float, label: str) -> Measurement: ...
    def stow(self) -> None: ...
    def ephemeris(self, t: float) -> Ephemeris: ...
    def truth(self, t: float) -> tuple[float, float, float] | None:
        """(target x, target y, pointing error) where a simulator knows them, else None."""


@dataclass
class SessionResult:
    steps: list[AgentStep] = field(default_factory=list)
    phase: str = "DONE"
    message: str = ""
    rise_t: float | None = None
    acquire_steps: int = 0
    steps_lost: int = 0                                       # abandoned (and redone) for an outage
    outages: list[dict] = field(default_factory=list)        # what was away, and for how long
    ignored_reports: int = 0                                  # mount telemetry the mount's own state contradicted
    gains: list[float] = field(default_factory=list)         # the true beam gain of every scan and aim dwell
    wait_s: float = 0.0                                       # time in WAIT: the aim out of the mount's reach
    waits: list[dict] = field(default_factory=list)          # each wait: when it began, how long, why
    passes: list | None = None                                # program track on Az/El: the passes (keyhole)
    crossings: list[dict] = field(default_factory=list)      # each keyhole crossed: when left, when met

    def summary(self, scenario: Scenario, policy: str, seed: int, wall_s: float) -> dict:
        scored = [s for s in self.steps if s.scored]
        stats = error_stats([s.error_deg for s in scored])
        sim_s = (self.steps[-1].t - scenario.t_start) if self.steps else 0.0
        efficiency = on_source_efficiency(self.gains)
        return {**{k: v for k, v in stats.items() if k != "n"}, "mean_snr_db": mean_db([s.aim_snr_db for s in scored]),
                "efficiency": efficiency, "loss_db": loss_db(efficiency),
                "steps": len(self.steps), "scored_steps": stats["n"], "sim_s": sim_s, "wall_s": wall_s,
                "policy": policy, "scenario": scenario.name, "seed": seed, "phase": self.phase,
                "rise_t": self.rise_t, "message": self.message, "steps_lost": self.steps_lost,
                "outages": list(self.outages), "ignored_reports": self.ignored_reports,
                "wait_s": self.wait_s, "waits": list(self.waits),
                **keyhole_summary(self.passes, self.steps, scored, self.crossings)}


def keyhole_passes(scenario: Scenario) -> list | None:
    """On an Az/El mount in program track, the session's passes with their keyhole spans and the
    shortest crossing of each (shared/physics/passes.py), from the tracker's ephemeris spec; None
    elsewhere."""
    if not (scenario.agent.program_track and scenario.config.mount.geometry == "azel"):
        return None
    from shared.physics import passes
    from shared.physics.targets import direct_azel

    site = scenario.config.site
    return passes.find_passes(direct_azel(scenario.ephemeris_target, site), scenario.t_start, scenario.t_end,
                              site.elevation_limit_deg, step_s=10.0, mount=scenario.config.mount)


def keyhole_summary(found: list | None, steps: list[AgentStep], scored: list[AgentStep], crossings: list[dict]) -> dict:
    """On an Az/El mount in program track: the keyhole of the session's passes (where the ephemeris
    is in the zenith keyhole or turns its azimuth faster than the axis can), the least time out of
    the beam crossing it costs at the axis rates (shared/physics/passes.py), and the session's own
    gap: from leaving the target to meeting it again for each crossing made (where a span was not
    crossed, the span itself).  The errors outside the gap leave out the steps inside it and the
    first one after each (the reacquisition, whose error is given)."""
    if found is None:
        return {}
    spans = [span for p in found for span in p.keyhole_spans]
    gaps = [(c["left"], c["met"]) for c in crossings]
    gaps += [(a, b) for a, b in spans if not any(left <= b and a <= met for left, met in gaps)]
    inside = {s.step for s in steps if any(a <= s.t <= b for a, b in gaps)}
    after = {next((s.step for s in steps if s.t > b), None) for _, b in gaps} - {None}
    outside = error_stats([s.error_deg for s in scored if s.step not in inside | after])
    return {"keyhole_s": sum(b - a for a, b in spans),
            "keyhole_min_gap_s": sum(p.keyhole_min_gap_s or 0.0 for p in found),
            "keyhole_gap_s": sum(b - a for a, b in gaps), "keyhole_steps": len(inside), "crossings": list(crossings),
            "reacquire_error_deg": [s.error_deg for s in steps if s.step in after],
            "mae_outside_gap_deg": outside["mae_deg"], "max_outside_gap_deg": outside["max_deg"]}


class TrackingSession:
    def __init__(self, scenario: Scenario, policy: Policy, telescope: Telescope, session_id: str = "",
                 on_step: Callable[[AgentStep], None] | None = None, stop_event: threading.Event | None = None,
                 on_park: Callable[[float], None] | None = None):
        self.scenario = scenario
        self.policy = policy
        self.tel = telescope
        self.session_id = session_id
        self.on_step = on_step or (lambda s: None)
        self.on_park = on_park or (lambda t: None)
        self.stop_event = stop_event or threading.Event()
        self.cfg = scenario.config
        self.agent = scenario.agent
        sim = scenario.config.sim
        self.dwell_s = sim.dwell_s
        self.beamwidth = sim.beamwidth_deg
        self.layout = StepLayout.of(scenario.config.mount, scenario.agent.max_step_deg)
        # First guess of the time from the last scan to the aim dwell's middle; then measured.
        self.aim_lead_s = first_lead_s(sim)
        self.phase = SessionPhase.IDLE
        self.t = scenario.t_start
        self.result = SessionResult()
        self._last_truth: tuple[float, float, float] | None = None  # of the last scan or aim dwell
        # Program track (agent_svc/frame.py): the policy steers an offset on the ephemeris.
        self.frame = EphemerisFrame(self._ephemeris_xy) if scenario.agent.program_track else SkyFrame()
        self._last_sky = (math.nan, math.nan)  # where the last move was sent, on the sky
        self._here: tuple[float, float] | None = None  # where the encoders said the dish arrived last
        self._here_axes: tuple[float, float] | None = None  # the same in the mount's axes: its wrap's turn
        self._aim_offset = (0.0, 0.0)  # program track: the offset the last dwell on the estimate was sent to
        self._following: tuple[float, tuple[float, float]] | None = None  # program track: (arrival, sky rate)
        self.move_lead = MoveLead(scenario.config.mount)  # program track: how far ahead a move aims
        # Program track on Az/El: when to leave the target before each zenith keyhole, and where to meet it.
        self.result.passes = keyhole_passes(scenario)
        self._crossings = sorted(c for p in self.result.passes or () for c in p.keyhole_crossings)
        self._pending_move: tuple[float, float | None] | None = None  # (its start, its servo time)
        self.wrap = WrapPlan(scenario)  # Az/El: the turn of the cable wrap each meeting with the pass takes
        self._meeting = False  # the next move meets the pass again (after a wait): its turn is planned
        self._wait_until: float | None = None  # program track: when the target is back in reach (agent_svc/reach.py)

    # --- helpers ---------------------------------------------------------------------
    def _enter(self, phase: SessionPhase) -> None:
        self.phase = check_transition(SESSION_TRANSITIONS, self.phase, phase)

    def _check_stop(self) -> None:
        if self.stop_event.is_set():
            raise TrackingStopped("stopped by command")

    def _ephemeris_xy(self, t: float) -> tuple[float, float]:
        e = self.tel.ephemeris(t)
        return e.x_deg, e.y_deg

    def _dwell(self, label: str, x: float, y: float, duration_s: float | None = None) -> Dwell:
        """Measure where the dish is (x, y: its encoders, on the sky); the dwell in the policy's frame."""
        m = self.tel.dwell(duration_s or self.dwell_s, label)
        if m.t_start < self.t - CLOCK_SLACK_S:
            raise WorldDisturbed(f"the clock went back from {self.t:.3f} to {m.t_start:.3f} during the session "
                                 "(the world was reloaded under it)")
        self.t = m.t_end
        t_mid = 0.5 * (m.t_start + m.t_end)
        if label in ("scan", "aim"):
            if self._following is not None:  # the dish moved on from where it arrived: where it was at mid-dwell
                t_arrived, (rx, ry) = self._following
                self._here = (x + rx * (m.t_end - t_arrived), y + ry * (m.t_end - t_arrived))  # and is now
                x, y = x + rx * (t_mid - t_arrived), y + ry * (t_mid - t_arrived)
            x, y = self.frame.to_policy(x, y, t_mid)
            if self._pending_move is not None:
                started, servo_s = self._pending_move
                self.move_lead.fold(servo_s, t_mid - started)
                self._pending_move = None
        # Without doubt ([agent] doubt = false) the receiver's RFI quality is not heeded.
        dwell = Dwell(x, y, m.snr_linear, m.snr_db, t_mid, m.quality if self.agent.doubt else 1.0)
        if label in ("scan", "aim"):
            # What the observation collected (where a simulator knows the truth): the signal kept.
            self._last_truth = self.tel.truth(dwell.t)
            if self._last_truth is not None:
                self.result.gains.append(beam.gain(self._last_truth[2], self.beamwidth))
        return dwell

    def _goto(self, x: float, y: float, rate: tuple[float, float] | None = None, meet_t: float | None = None) -> Arrival:
        """Go to X/Y (with `rate`: and follow it); `meet_t`: the slew meets the pass at that time, on
        the cable wrap's turn that holds the rest of it (agent_svc/wrap.py)."""
        self._last_sky = (x, y)
        near_az = None
        if meet_t is not None:
            near_az = self.wrap.az_for(meet_t, self._here_axes[0] if self._here_axes is not None else None)
        arr = self.tel.goto(x, y, rate, near_az)
        self.t = max(self.t, arr.t)
        self._here, self._here_axes = (arr.x_deg, arr.y_deg), arr.axes
        self._following = (arr.t, rate) if rate is not None else None
        return arr

    def _move(self, x: float, y: float) -> Arrival:
        """Go to a point of the policy's frame: in program track, the offset on the ephemeris at the
        time the dwell there is expected (one move and half a dwell ahead), within the limits."""
        if self.frame.program_track:
            lead, servo_s = self.aim_lead_s, None
            for _ in range(ITERATIONS):  # where the target is when the dish gets there and its dwell begins
                sky = self._clamp(*self.frame.to_sky(x, y, self.t + lead - self.dwell_s / 2))
                servo_s = self.move_lead.servo_s(self._here, sky, self._here_axes) if self._here is not None else None
                # Never less than the move itself takes at the axes' rates: a slew before the line is
                # learnt (the acquisition's catch-up) is as long as its travel, not one step's lead.
                lead = max(self.move_lead.lead_s(servo_s, self.aim_lead_s), (servo_s or 0.0) + self.dwell_s / 2)
            # The dish arrives where the target (and the offset) will be when the dwell begins, and
            # follows it at the ephemeris' rate through the dwell, as an antenna control unit does.
            t_start = self.t + lead - self.dwell_s / 2
            x0, y0 = self._clamp(*self.frame.to_sky(x, y, t_start))
            x1, y1 = self.frame.to_sky(x, y, t_start + 1.0)
            self._pending_move = (self.t, servo_s)
            meet_t, self._meeting = (t_start if self._meeting else None), False
            return self._goto(x0, y0, (x1 - x0, y1 - y0), meet_t)
        return self._goto(x, y)

    def _clamp(self, x: float, y: float) -> tuple[float, float]:
        x, y = self.layout.clamp(np.array([x, y], dtype=float))
        return float(x), float(y)

    def _scan_points(self, plan: ScanPlan) -> list[tuple[float, float]]:
        """The first n_scans points of the scan circle, rotated by the plan's rotation."""
        n = plan.n_scans
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= SCAN_POINTS:
            raise PolicyFault(f"policy {self.policy.name!r} asked for {n!r} scan dwells; a step has 0 to {SCAN_POINTS}")
        if not (math.isfinite(plan.radius_deg) and math.isfinite(plan.rotation_deg)):
            raise PolicyFault(f"policy {self.policy.name!r} asked for a scan of radius {plan.radius_deg!r} "
                              f"rotated {plan.rotation_deg!r} deg")
        points = self.layout.scan_points(np.array([[plan.x_deg, plan.y_deg]], dtype=float),
                                         np.array([plan.radius_deg], dtype=float),
                                         np.array([plan.rotation_deg], dtype=float))[0, :n]
        return [(float(x), float(y)) for x, y in points]

    def _ready_to_track(self, eph: Ephemeris) -> bool:
        # The whole scan circle must clear the elevation limit, or the mount refuses the low point.
        margin = self.policy.max_scan_radius_deg + 0.1
        return eph.above_limit and eph.el_deg >= self.cfg.site.elevation_limit_deg + margin

    # --- the loop --------------------------------------------------------------------
    def run(self) -> SessionResult:
        sc, agent = self.scenario, self.agent
        known_start: Ephemeris | None = None
        prev_aims: list[Dwell] = []
        step_no, tracked = 0, 0
        acquired = False  # the policy has been started on this pass (a wait in program track resumes it)
        try:
            while self.t < sc.t_end:
                self._check_stop()
                try:
                    t_next = self.t + self.aim_lead_s
                    if agent.knowledge == "start" and known_start is not None:
                        ex, ey = known_start.x_deg, known_start.y_deg
                        el = float(coords.elevation_of_xy(*self.policy.estimate()))
                        eph = Ephemeris(ex, ey, el, el >= self.cfg.site.elevation_limit_deg)
                    else:
                        eph = self.tel.ephemeris(t_next)
                    if not self._ready_to_track(eph):
                        if self.phase in ("ACQUIRE", "TRACK"):
                            self.result.message = "target set below the elevation limit"
                        if self.phase != "PARKED":
                            self._enter(SessionPhase.PARKED)
                            self.tel.stow()
                            acquired = False
                        # Keep measuring while parked: it passes the time and the record stays continuous.
                        self._dwell("park", 0.0, 0.0, min(agent.park_dwell_s, max(sc.t_end - self.t, 1e-3)))
                        self.on_park(self.t)
                        continue
                    if self.phase == "WAIT" and acquired and self.frame.program_track:
                        # Back within reach: the offset on the ephemeris is still the pointing error's.
                        self._enter(SessionPhase.TRACK if tracked >= agent.acquire_steps else SessionPhase.ACQUIRE)
                    if self.phase not in ("ACQUIRE", "TRACK"):
                        eph, first = self._acquire(eph)
                        acquired = True
                        if agent.knowledge == "start" and known_start is None:
                            known_start = eph
                        self.result.rise_t = self.result.rise_t or self.t
                        self._enter(SessionPhase.ACQUIRE)
                        tracked, prev_aims = 0, [first]
                    # Leave for a keyhole crossing rather than start a step that would end after its time
                    # (one whose meeting has passed, while the dish was parked, is dropped).
                    while self._crossings and self._crossings[0][1] <= self.t:
                        self._crossings.pop(0)
                    if self._crossings and acquired and self._crossings[0][0] <= self.t + self._last_step_s():
                        self._cross_keyhole(*self._crossings.pop(0))
                        continue
                    _, prev_aims = self._step(step_no, eph, prev_aims)
                    step_no += 1
                    tracked += 1
                    if self.phase == "ACQUIRE" and tracked >= agent.acquire_steps:
                        self._enter(SessionPhase.TRACK)
                        self.result.acquire_steps = tracked
                except StepInterrupted:
                    # A service was away mid-step (its outage is in tel.outages): the step's dwells are
                    # stale, so it is dropped, not recorded, and the loop does it again.
                    self.result.steps_lost += 1
                except AimUnreachable as exc:
                    self._wait(str(exc))
            self.result.phase = "DONE"
        except (WorldDisturbed, ServiceLost, PolicyFault) as exc:
            self.result.phase, self.result.message = "ERROR", str(exc)
        except TrackingStopped as exc:
            self.result.phase, self.result.message = "STOPPED", str(exc)
        return self.result

    def _wait(self, why: str) -> None:
        """The mount cannot point where the target is (its mask, limits or keyhole): on program track,
        go once a wait to where its path is back in reach (_park_for_wait), else hold where the dish
        is; dwell a step's time (or until the target is in reach) and try again.  The time waited,
        the move to the waiting point with it, goes in the summary."""
        last = self.result.waits[-1] if self.result.waits else None
        t0 = self.t
        new = last is None or last["steps"] != len(self.result.steps)  # a step since the last: a new wait
        if new:
            self.result.waits.append({"t": self.t, "seconds": 0.0, "why": why, "steps": len(self.result.steps)})
        if self.phase != "WAIT":
            self._enter(SessionPhase.WAIT)
        if new:  # once a wait: where to wait for it
            self._wait_until = self._park_for_wait()
        self._meeting = True
        hold = paper_step_s(self.cfg.sim)
        if self._wait_until is not None:  # try again when the move would meet it in reach
            hold = min(hold, max(self._wait_until - self.aim_lead_s - self.t, self.dwell_s))
        self._dwell("wait", 0.0, 0.0, min(hold, max(self.scenario.t_end - self.t, 1e-3)))
        self.result.wait_s += self.t - t0
        self.result.waits[-1]["seconds"] += self.t - t0
        self.on_park(self.t)

    def _park_for_wait(self) -> float | None:
        """Program track: go where the target's coming path (the ephemeris plus the policy's offset)
        is first back in reach, on the wrap's turn for the rest of the pass, and say when that is;
        None where it is not soon (the dish holds where it is, and the session asks each step)."""
        if not self.frame.program_track:
            return None
        offset = self.policy.estimate()
        path = lambda t: self._clamp(*self.frame.to_sky(*offset, t))
        margin = self.policy.max_scan_radius_deg + 0.1  # the scan circle's, as _ready_to_track asks
        t_meet = next_in_reach(path, self.t, self.scenario.t_end, geometry_of(self.cfg.mount),
                               self.cfg.site.elevation_limit_deg + margin)
        if t_meet is None:
            return None
        try:
            self._goto(*path(t_meet), meet_t=t_meet)
        except AimUnreachable:  # the mount knows better (its limits changed): hold
            return None
        return t_meet

    def _last_step_s(self) -> float:
        """How long the last step took (the lead, before there are two)."""
        steps = self.result.steps
        return steps[-1].t - steps[-2].t if len(steps) >= 2 else self.aim_lead_s

    def _cross_keyhole(self, t_leave: float, t_meet: float) -> None:
        """Near an Az/El mount's zenith the azimuth cannot keep up: leave the target when the shortest
        crossing says (shared/physics/passes.py), slew to where it will be at t_meet with the offset
        the policy has, and wait there for it; the steps go on from there."""
        left = self.t
        self._goto(*self._clamp(*self.frame.to_sky(*self.policy.estimate(), t_meet)), meet_t=t_meet)
        if self.t < t_meet - self.dwell_s / 2:
            self._dwell("wait", 0.0, 0.0, t_meet - self.dwell_s / 2 - self.t)
        self.result.crossings.append({"left": left, "met": self.t, "planned": [t_leave, t_meet]})

    def _acquire(self, eph: Ephemeris) -> tuple[Ephemeris, Dwell]:
        """Slew to the target, start the policy from the ephemeris (plus any offset) where the target
        is on arrival, and dwell there: that first dwell is the step loop's previous aim."""
        a = self.agent
        self._goto(*self._clamp(eph.x_deg + a.start_offset_x_deg, eph.y_deg + a.start_offset_y_deg), meet_t=self.t)
        velocity = (0.0, 0.0)  # and on program track: the offset the policy steers does not move
        if a.knowledge == "ephemeris" or self.result.rise_t is None:
            eph = self.tel.ephemeris(self.t)
        if a.knowledge == "ephemeris" and not self.frame.program_track:
            # The ephemeris' rate starts the motion model, so the first aims lead the source.
            ahead = self.tel.ephemeris(self.t + RATE_BASELINE_S)
            velocity = ((ahead.x_deg - eph.x_deg) / RATE_BASELINE_S, (ahead.y_deg - eph.y_deg) / RATE_BASELINE_S)
        if self.frame.program_track:  # the offset starts where [agent] puts it
            start = self._aim_offset = (a.start_offset_x_deg, a.start_offset_y_deg)
        else:
            start = self._clamp(eph.x_deg + a.start_offset_x_deg, eph.y_deg + a.start_offset_y_deg)
        self.policy.reset(*start, self.t, velocity)
        arr = self._move(*start)
        return eph, self._dwell("aim", arr.x_deg, arr.y_deg)

    def _step(self, step_no: int, eph: Ephemeris, prev_aims: list[Dwell]) -> tuple[AgentStep, list[Dwell]]:
        plan = self.policy.scan_plan(self.t + self.aim_lead_s / 2)
        gains_from = len(self.result.gains)  # this step's dwells' true gains, where the truth is known
        scans: list[Dwell] = []
        scans_sky: list[tuple[float, float]] = []  # where the encoders were, for the record
        for x, y in self._scan_points(plan):
            self._check_stop()
            arr = self._move(x, y)
            scans_sky.append((arr.x_deg, arr.y_deg))
            scans.append(self._dwell("scan", arr.x_deg, arr.y_deg))
        t_scan_end = self.t
        eph_aim = None
        if self.policy.needs_ephemeris:
            eph_aim = (eph.x_deg, eph.y_deg)
            if self.frame.program_track:  # the ephemeris' own offset, from the frame's (cached) ephemeris
                t_aim = self.t + self.aim_lead_s
                eph_aim = self.frame.to_policy(*self.frame.ephemeris_xy(t_aim), t_aim)
            elif self.agent.knowledge == "ephemeris":
                e = self.tel.ephemeris(self.t + self.aim_lead_s)
                eph_aim = (e.x_deg, e.y_deg)
        prev_aim = prev_aims[-1] if prev_aims else None
        ax, ay = self.policy.aim(StepInput(scans, prev_aim, self.t + self.aim_lead_s, eph_aim, self.beamwidth,
                                           tuple(prev_aims)))
        ax, ay = self._on_estimate(prev_aim, ax, ay) if prev_aim is not None else self._clamp(ax, ay)
        self._check_stop()
        arr = self._move(ax, ay)
        aim_cmd, aim_sky = self._last_sky, (arr.x_deg, arr.y_deg)
        aims = [self._dwell("aim", arr.x_deg, arr.y_deg)]
        truths = [self._last_truth]  # each asked at its aim dwell's middle (_dwell)
        self.aim_lead_s = aims[0].t - t_scan_end
        # The dwells the plan did not scan go on the estimate, re-aimed for each (the target moves).
        aim_at = getattr(self.policy, "aim_at", None)
        for _ in range(reaims(len(scans))):
            self._check_stop()
            x, y = aim_at(self.t + self.aim_lead_s) if aim_at else (ax, ay)
            x, y = self._on_estimate(aims[0], x, y)
            arr = self._move(x, y)
            aims.append(self._dwell("aim", arr.x_deg, arr.y_deg))
            truths.append(self._last_truth)
        observe_aims = getattr(self.policy, "observe_aims", None)
        if observe_aims:
            observe_aims(tuple(aims))
        ex, ey = self.frame.to_sky(*self.policy.estimate(), aims[0].t)
        known = [t for t in truths if t is not None]
        truth = truths[0]
        rec = AgentStep(
            session_id=self.session_id, step=step_no, phase=self.phase, t=aims[0].t,
            scan_x_deg=[x for x, _ in scans_sky], scan_y_deg=[y for _, y in scans_sky],
            scan_snr_db=[d.snr_db for d in scans], scan_radius_deg=plan.radius_deg if scans else 0.0,
            aim_cmd_x_deg=aim_cmd[0], aim_cmd_y_deg=aim_cmd[1], aim_x_deg=aim_sky[0], aim_y_deg=aim_sky[1],
            aim_snr_db=sum(d.snr_db for d in aims) / len(aims), aim_dwells=len(aims),
            est_x_deg=ex, est_y_deg=ey,
            true_x_deg=truth[0] if truth else None, true_y_deg=truth[1] if truth else None,
            # The pointing error of the step's dwells on the estimate: the aim's, or their mean.
            error_deg=sum(t[2] for t in known) / len(known) if len(known) == len(truths) else None,
            scored=self.scenario.meta.score_from == "rise" or self.phase == "TRACK",
            kept=on_source_efficiency(self.result.gains[gains_from:]) if len(known) == len(truths) else None,
            scan_quality=[d.quality for d in scans], aim_quality=min(d.quality for d in aims))
        self.result.steps.append(rec)
        self.on_step(rec)
        return rec, aims

    def _on_estimate(self, origin: Dwell, x: float, y: float) -> tuple[float, float]:
        """A dwell on the estimate: no farther than the largest displacement per step (paper section
        2.3) per axis from `origin`, and within the mount's limits (in program track: the offset's
        change is limited, and the limits apply to the offset on the ephemeris, in _move)."""
        xy = np.array([[x, y]], dtype=float)
        if self.frame.program_track:
            # From the offset last commanded, not the one measured: a dish that lagged (an unwrap, a
            # long slew) says nothing of where the pointing error is, and must not drag the offset.
            x, y = self.layout.limit(np.array([self._aim_offset]), xy)[0]
            self._aim_offset = (float(x), float(y))
        else:
            x, y = self.layout.on_estimate(np.array([[origin.x_deg, origin.y_deg]]), xy)[0]
        return float(x), float(y)
