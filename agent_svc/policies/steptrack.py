"""`steptrack`: the classical hill climb.  Move to the strongest of the four points;
shrink the scan when the centre was strongest, widen it when the peak was off-centre."""

from __future__ import annotations

from agent_svc.policies.base import ScanPlan, StepInput


class StepTrackPolicy:
    name = "steptrack"
    needs_ephemeris = False

    def __init__(self, scan_radius_deg: float = 1.0, min_radius_deg: float = 0.1,
                 shrink: float = 0.8, grow: float = 1.25):
        self.max_radius = scan_radius_deg
        self.min_radius = min(min_radius_deg, scan_radius_deg)
        self.shrink, self.grow = shrink, grow
        self.radius = scan_radius_deg
        self.xy = (0.0, 0.0)

    def reset(self, x_deg, y_deg, t):
        self.xy = (x_deg, y_deg)
        self.radius = self.max_radius

    def scan_plan(self, t_scan):
        return ScanPlan(self.xy[0], self.xy[1], self.radius)

    def aim(self, step: StepInput):
        candidates = list(step.scans) + ([step.previous_aim] if step.previous_aim else [])
        best = max(candidates, key=lambda d: d.snr_linear)
        if best is step.previous_aim:
            self.radius = max(self.min_radius, self.radius * self.shrink)
        else:
            self.radius = min(self.max_radius, self.radius * self.grow)
            self.xy = (best.x_deg, best.y_deg)
        return self.xy

    def estimate(self):
        return self.xy
