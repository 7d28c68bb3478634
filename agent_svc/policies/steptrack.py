"""`steptrack`: the classical hill climb.  Step part of the way towards the strongest of
the four points; shrink the scan when the centre was strongest, widen it when the peak
was off-centre.  No model of the beam and no prediction: the baseline a fit must beat."""

from __future__ import annotations

from agent_svc.policies.base import ScanPlan, StepInput


class StepTrackPolicy:
    name = "steptrack"
    needs_ephemeris = False

    def __init__(self, scan_radius_deg: float = 1.0, min_radius_deg: float = 0.1,
                 shrink: float = 0.8, grow: float = 1.25, step_fraction: float = 1.0):
        self.max_radius = self.max_scan_radius_deg = scan_radius_deg
        self.min_radius = min(min_radius_deg, scan_radius_deg)
        self.shrink, self.grow = shrink, grow
        self.step_fraction = step_fraction
        self.radius = scan_radius_deg
        self.xy = (0.0, 0.0)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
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
            f = self.step_fraction
            self.xy = (self.xy[0] + f * (best.x_deg - self.xy[0]), self.xy[1] + f * (best.y_deg - self.xy[1]))
        return self.xy

    def estimate(self):
        return self.xy
