"""The session's telescope wired straight to a simulated World, in one process.

Same contract as agent_svc/telescope.py (the bus), with the mount's safety
checks and deadband from mount_svc.safety, so in-process runs and stack runs
of one scenario and seed take the same steps.
"""

from __future__ import annotations

from agent_svc.session import Arrival, Ephemeris, Measurement, TrackingStopped
from mount_svc.safety import Rejected, check_position, within_deadband
from sdr_svc.estimator import SnrEstimator
from shared.scenario import Scenario
from shared.targets import make_track
from sim_svc.world import World


class LocalTelescope:
    def __init__(self, world: World, scenario: Scenario):
        self.world = world
        self.cfg = scenario.config
        self.ephem = make_track(scenario.target, scenario.config.site)
        pose = world.read()
        self.commanded = (pose.x_enc_deg, pose.y_enc_deg)
        self.measured = self.commanded
        r = scenario.config.receiver
        self.estimator = SnrEstimator(r.carrier_bin, r.search_bins, r.floor_dwells)
        self.gains: list[float] = []  # the true beam gain of every scan and aim dwell (on-source efficiency)

    def _move(self, x: float, y: float, is_stow: bool = False) -> Arrival:
        try:
            check_position(x, y, self.cfg.mount, self.cfg.site, is_stow=is_stow)
        except Rejected as exc:
            raise TrackingStopped(f"mount rejected goto: {exc}") from None
        if within_deadband(x, y, *self.commanded, self.cfg.mount.deadband_deg):
            return Arrival(*self.measured, self.world.t)
        self.commanded = (x, y)
        p = self.world.goto(x, y, self.cfg.mount.rate_x_deg_s, self.cfg.mount.rate_y_deg_s)
        self.measured = (p.x_enc_deg, p.y_enc_deg)
        return Arrival(p.x_enc_deg, p.y_enc_deg, p.t)

    def goto(self, x_deg, y_deg) -> Arrival:
        return self._move(x_deg, y_deg)

    def stow(self) -> None:
        self._move(self.cfg.mount.stow_x_deg, self.cfg.mount.stow_y_deg, is_stow=True)

    def dwell(self, duration_s, label) -> Measurement:
        block = self.world.iq(duration_s)
        est = self.estimator(block.iq, block.carrier_bin)
        if label in ("scan", "aim"):
            self.gains.append(self.world.truth(0.5 * (block.t_start + block.t_end)).gain)
        return Measurement(est.snr_linear, est.snr_db, block.t_start, block.t_end)

    def ephemeris(self, t) -> Ephemeris:
        x, y = self.ephem.xy_at(t)
        _, el = self.ephem.azel([t])
        return Ephemeris(x, y, float(el[0]), bool(el[0] >= self.cfg.site.elevation_limit_deg))

    def truth(self, t):
        s = self.world.truth(t)
        return s.target_x_deg, s.target_y_deg, s.error_deg


def run_inprocess(scenario: Scenario, policy_name: str, seed: int | None = None, on_step=None,
                  session_id: str = "inprocess") -> dict:
    """One session entirely in this process; returns the same summary as a stack run, plus the
    on-source efficiency and the session's result (under "_result")."""
    import time

    from agent_svc.policies import policy_for
    from agent_svc.session import TrackingSession
    from shared.metrics import on_source_efficiency

    scenario = scenario.with_seed(seed)
    world = World(scenario, speed=0.0)
    policy = policy_for(policy_name, scenario)
    telescope = LocalTelescope(world, scenario)
    wall0 = time.perf_counter()
    result = TrackingSession(scenario, policy, telescope, session_id, on_step).run()
    summary = result.summary(scenario, policy_name, scenario.seed, time.perf_counter() - wall0)
    return summary | {"on_source_efficiency": on_source_efficiency(telescope.gains), "_result": result}
