"""A whole session in one process: the agent's loop, the real mount core and the SDR's
estimator, wired straight to a simulated World with no bus.

The mount is `mount_svc.core.MountCore` itself, over a driver on the World (the
same world the simulator service serves to the mount's `sim` driver), with its
motions run inline: every goto goes through the mount's validation, deadband and
state machine, as on the stack.  So in-process runs and stack runs of one
scenario and seed take the same steps (tests/test_bench.py holds them equal).
"""

from __future__ import annotations

import time
from pathlib import Path

from agent_svc.pointing import PointingLearner
from agent_svc.policies import policy_for
from agent_svc.session import AimUnreachable, Arrival, Ephemeris, Measurement, TrackingSession, TrackingStopped
from mount_svc.core import MountCore
from mount_svc.drivers.base import DriverPose
from sdr_svc.estimator import SnrEstimator
from sdr_svc.spectrum import LineReceiver
from services.bus import InlineWorker
from shared.protocol.messages import Command, DwellRequest, MountGoto, MountState, Reply, Unreachable
from shared.paths import sessions_dir
from shared.scenario import Scenario
from shared.physics.targets import make_track
from sim_svc.world import World

COMMANDER = "agent/inprocess"


class WorldMountDriver:
    """The mount driver interface (mount_svc.drivers.base.MountDriver) straight on a World:
    what sim_svc serves on the bus to the `sim` driver, without the bus."""

    def __init__(self, world: World):
        self.world = world

    follows_drift = True

    def goto(self, axis1_deg, axis2_deg, rate1_deg_s, rate2_deg_s, drift=None) -> DriverPose:
        p = self.world.goto(axis1_deg, axis2_deg, rate1_deg_s, rate2_deg_s, drift)
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg, p.stopped)

    def stop(self) -> None:
        self.world.stop()

    def read(self) -> DriverPose:
        p = self.world.read()
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg)

    def home(self) -> DriverPose | None:
        p = self.world.home()
        return DriverPose(p.t, p.axis1_enc_deg, p.axis2_enc_deg)

    def close(self) -> None:
        pass


class LocalTelescope:
    """The session's telescope (agent_svc.session.Telescope) on the mount core and a World."""

    def __init__(self, world: World, scenario: Scenario):
        self.world = world
        self.cfg = scenario.config
        # What the tracker believes ([agent] ephemeris, else [target]); the World holds the truth.
        self.ephem = make_track(scenario.ephemeris_target, scenario.config.site)
        self._states: list[MountState] = []
        self.mount = MountCore(WorldMountDriver(world), scenario.config, self._states.append,
                               motion=InlineWorker())
        r = scenario.config.receiver
        self.estimator = SnrEstimator(r.carrier_bin, r.search_bins, r.floor_dwells, r.flagging)
        # The hydrogen line's SNR instead of a carrier's, as the SDR service measures it (no FITS here).
        self.line = LineReceiver(r, scenario.config.site) if r.mode == "hi" else None
        self._pointing = DwellRequest(duration_s=1.0)  # the last goto and its arrival, as BusTelescope sends

    def _command(self, verb: str, msg) -> MountState:
        """One mount command; with inline motions the last state published is its outcome."""
        self._states.clear()
        reply: Reply = self.mount.handle(verb, msg, COMMANDER)
        if not reply.accepted:
            stop = AimUnreachable if isinstance(reply.data, Unreachable) else TrackingStopped
            raise stop(f"mount rejected {verb}: {reply.reason}")
        st = self._states[-1]
        if not st.arrived or st.cmd_id != reply.cmd_id:
            raise TrackingStopped(f"mount stopped: {st.state} ({st.reason})")
        return st

    def goto(self, x_deg, y_deg, rate=None, near_az_deg=None) -> Arrival:
        st = self._command("goto", MountGoto(commander=COMMANDER, x_deg=x_deg, y_deg=y_deg, track=True,
                                             near_az_deg=near_az_deg,
                                             rate_x_deg_s=rate[0] if rate else None,
                                             rate_y_deg_s=rate[1] if rate else None))
        self._pointing = DwellRequest(duration_s=1.0, commanded_x_deg=x_deg, commanded_y_deg=y_deg,
                                      measured_x_deg=st.measured_x_deg, measured_y_deg=st.measured_y_deg)
        return Arrival.of(st)

    def stow(self) -> None:
        self._command("stow", Command(commander=COMMANDER, reason="target below limit"))

    def dwell(self, duration_s, label) -> Measurement:
        block = self.world.iq(duration_s)
        est = (self.line(block.iq, block.t_start, block.t_end, block.sample_rate_hz, self._pointing) if self.line
               else self.estimator(block.iq, block.carrier_bin))
        return Measurement(est.snr_linear, est.snr_db, block.t_start, block.t_end, getattr(est, "quality", 1.0))

    def ephemeris(self, t) -> Ephemeris:
        x, y = self.ephem.xy_at(t)
        _, el = self.ephem.azel([t])
        return Ephemeris(x, y, float(el[0]), bool(el[0] >= self.cfg.site.elevation_limit_deg))

    def truth(self, t):
        s = self.world.truth(t)
        return s.target_x_deg, s.target_y_deg, s.error_deg

    def close(self) -> None:
        self.mount.close()


def run_inprocess(scenario: Scenario, policy_name: str, seed: int | None = None, on_step=None,
                  session_id: str = "inprocess", sessions: str | Path | None = None) -> dict:
    """One session entirely in this process; returns the same summary as a stack run (its `efficiency`
    too, from the same truth), and the session's result (under "_result").  With `[agent]
    pointing_model` on, the model's file is in `sessions` (default: the sessions folder), as the
    agent's is in its own, and the summary's "pointing_model" says what it learned."""
    scenario = scenario.with_seed(seed)
    learner = PointingLearner.for_scenario(scenario, sessions or sessions_dir(), policy_name, session_id)
    world = World(scenario, speed=0.0)
    policy = policy_for(policy_name, scenario)
    local = LocalTelescope(world, scenario)
    telescope = learner.wrap(local) if learner else local

    def observe(step):
        if learner:
            learner.on_step(step)
        if on_step:
            on_step(step)

    wall0 = time.perf_counter()
    try:
        result = TrackingSession(scenario, policy, telescope, session_id, observe).run()
    finally:
        local.close()
    summary = result.summary(scenario, policy_name, scenario.seed, time.perf_counter() - wall0)
    if learner:
        summary["pointing_model"] = learner.finish()
    return summary | {"_result": result}
