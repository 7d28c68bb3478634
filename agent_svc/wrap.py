"""Which turn of an Az/El mount's cable wrap a pass is met on.

A cable wrap longer than a turn (0-450 deg, say) points at most azimuths two ways.  The mount takes
the turn nearest where the dish is, which is right for each small move of a track but can be wrong
for the slew that meets a pass: a pass whose azimuth runs 60 -> 0 -> 340 deg, met from 0, starts
at 60 and must unwrap at 0, where starting at 420 holds it to the end.  So the slews that meet a
pass (the acquisition, the end of a keyhole crossing, the first move after a wait) carry the turn
that holds the rest of the pass without an unwrap (`mount.goto` `near_az_deg`), as Gpredict and
antenna control units pick it before a pass; every other move keeps the mount's nearest rule.

The pass is found from the tracker's ephemeris spec (shared/physics/passes.py, from the time of
the meeting to the set or the session's end, at most WRAP_HORIZON_S ahead).
"""

from __future__ import annotations

from shared.physics import passes
from shared.scenario import Scenario

WRAP_HORIZON_S = 12 * 3600.0  # the rest of a pass is looked for this far ahead at most
MIN_SPAN_S = 1.0              # a meeting less than this before the session's end needs no plan


class WrapPlan:
    """The session's turn of the wrap for each meeting with its pass; `az_for` is None where the
    mount is X/Y or the tracker does not know the ephemeris (nothing to plan on)."""

    def __init__(self, scenario: Scenario):
        self.mount = scenario.config.mount
        self.limit_deg = scenario.config.site.elevation_limit_deg
        self.t_end = scenario.t_end
        self._azel = None
        self.active = self.mount.geometry == "azel" and scenario.agent.knowledge == "ephemeris"
        self._target, self._site = scenario.ephemeris_target, scenario.config.site

    def az_for(self, t: float, near_az_deg: float | None) -> float | None:
        """The target's azimuth at t on a turn that holds its pass from t to the set (of two, the
        nearer near_az_deg); None where nothing is planned: no plan, the target not up at t, or no
        turn that holds the rest of the pass."""
        t_end = min(self.t_end, t + WRAP_HORIZON_S)
        if not self.active or t_end - t < MIN_SPAN_S:
            return None
        if self._azel is None:
            from shared.physics.targets import direct_azel

            self._azel = direct_azel(self._target, self._site)
        found = passes.find_passes(self._azel, t, t_end, self.limit_deg, step_s=10.0, mount=self.mount)
        if not found or found[0].rises:  # the target is not up at t: the slew is to somewhere else
            return None
        return passes.turn_az(found[0].aos_az_deg, found[0].wrap_turns, near_az_deg)
