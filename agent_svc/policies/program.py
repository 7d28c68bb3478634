"""`program`: open loop on the ephemeris (the paper's TLE baseline).

It scans like every policy, so steps take the same time and the SNR stream is
comparable, but its aim ignores the scans.
"""

from __future__ import annotations

from agent_svc.policies.base import ScanPlan, StepInput


class ProgramPolicy:
    name = "program"
    needs_ephemeris = True

    def __init__(self, scan_radius_deg: float = 1.0):
        self.radius = self.max_scan_radius_deg = scan_radius_deg
        self.xy = (0.0, 0.0)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        self.xy = (x_deg, y_deg)

    def scan_plan(self, t_scan):
        return ScanPlan(self.xy[0], self.xy[1], self.radius)

    def aim(self, step: StepInput):
        if step.ephemeris_xy is not None:
            self.xy = step.ephemeris_xy
        return self.xy

    def estimate(self):
        return self.xy
