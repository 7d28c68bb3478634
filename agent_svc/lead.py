"""How far ahead a move on program track aims: from now to the middle of the dwell it is for.

On program track (agent_svc/frame.py) a move goes to where the target will be when the dish
dwells there, so the time to that dwell must be known before the move.  In the paper's timing
every move of a step takes the same time; a real mount (and servo timing) takes what its axes
need, and near an Az/El mount's zenith a move of one degree on the sky may need tens of degrees of
azimuth.  So the lead is learnt as a line in the move's servo time, the larger of each axis'
travel over its rate in the mount's own axes: lead = a + b x servo time, fitted to the moves made
(time from the end of one dwell to the middle of the next) with exponential forgetting, as
conscan learns its move time (agent_svc/policies/move_time.py, whose slope rule this shares).
Under the paper's timing the slope is zero and the lead is the measured one.
"""

from __future__ import annotations

import math

import numpy as np

from agent_svc.policies.move_time import MOVE_MEMORY, seconds_per_degree
from shared.config import MountConfig
from shared.physics.mount_geometry import OutOfReach, geometry_of

ITERATIONS = 3  # the target moves while the dish does: aim, time the move, aim again


class MoveLead:
    """The lead of one dish's moves on program track, learnt from its own moves."""

    def __init__(self, mount: MountConfig):
        self.geometry = geometry_of(mount)
        self.rates = np.array(mount.axis_rates, dtype=float)
        self.sums = np.zeros(5)  # weight, servo time, lead, servo time^2, servo time x lead

    def servo_s(self, from_xy: tuple[float, float], to_xy: tuple[float, float],
                near: tuple[float, float] | None = None) -> float | None:
        """The move's servo time at the mount's axis rates, or None where a point is out of reach.
        `near`: the mount's axes where the dish is, so that the move starts on the turn of the cable
        wrap the dish is on (an unwrap is a long move, and must be timed as one)."""
        try:
            a = self.geometry.to_axes(*from_xy, near)
            b = self.geometry.to_axes(*to_xy, a)  # the wrap's azimuth nearest where the dish is, as the mount takes
        except OutOfReach:
            return None
        return float(np.max(np.abs(np.subtract(b, a)) / self.rates))

    def lead_s(self, servo_s: float | None, measured_s: float) -> float:
        """The lead for a move of servo time servo_s: the line, or measured_s (the last step's lead)
        while there is no line to tell (too few moves, or all of one length: the paper's timing)."""
        w, sd, st, _, _ = self.sums
        slope = float(seconds_per_degree(self.sums[None])[0])
        if servo_s is None or slope == 0.0 or w <= 0:
            return measured_s
        lead = (st - slope * sd) / w + slope * servo_s
        return lead if math.isfinite(lead) and lead > 0 else measured_s

    def fold(self, servo_s: float | None, lead_s: float) -> None:
        """A move made: its servo time and the lead it took."""
        if servo_s is None or not (math.isfinite(lead_s) and lead_s > 0):
            return
        self.sums = (1.0 - MOVE_MEMORY) * self.sums + np.array([1.0, servo_s, lead_s, servo_s ** 2, servo_s * lead_s])
