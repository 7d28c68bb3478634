"""A tracking step's layout, for the live session (agent_svc/session.py) and the training
environment (trainer_svc/schedule_env.py) alike, n dishes at once (the session is n = 1).

A step (paper section 2.3, DESIGN section 4): the policy plans its scan at the middle of the
lead it expects from the scans to the aim; the dish dwells on the plan's first n_scans of the
three points on the circle, rotated by the plan's rotation, each within the mount's limits; the
policy aims, and the dish goes there, no farther than the largest step per axis from the last
dwell on the estimate, and dwells; then for each point it did not scan it dwells on the estimate
again, re-aimed for that dwell's time, no farther than the largest step from the aim dwell.
So a step has STEP_DWELLS dwells, and as many moves, whatever the allocation.  The lead is
measured every step, from the last scan's end to the aim dwell's middle; before the first step
it is one paper-timed move and half a dwell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent_svc.policies.base import SCAN_POINTS
from shared.physics import coords
from shared.config import MountConfig, SimConfig
from shared.physics.observation import scan_offsets_uv

STEP_DWELLS = SCAN_POINTS + 1  # the scans and the aim: the paper's step


def paper_move_s(sim: SimConfig) -> float:
    """One move of a step in the paper's timing: its share of the moving period."""
    return sim.moving_period_s / sim.moves_per_step


def first_lead_s(sim: SimConfig) -> float:
    """The lead from the last scan to the aim dwell's middle, before it has been measured."""
    return paper_move_s(sim) + sim.dwell_s / 2


def paper_step_s(sim: SimConfig) -> float:
    """A step's length in the paper's timing: a move and a dwell for each of its dwells."""
    return STEP_DWELLS * (paper_move_s(sim) + sim.dwell_s)


@dataclass(frozen=True)
class StepLayout:
    """Where a step's dwells go: the mount's limits and the largest step per axis."""

    lower: tuple[float, float]   # the mount's X and Y limits, deg
    upper: tuple[float, float]
    max_step_deg: float

    @classmethod
    def of(cls, mount: MountConfig, max_step_deg: float) -> "StepLayout":
        return cls((mount.x_min_deg, mount.y_min_deg), (mount.x_max_deg, mount.y_max_deg), max_step_deg)

    def clamp(self, xy: np.ndarray) -> np.ndarray:
        """X/Y (..., 2) within the mount's limits."""
        return np.clip(xy, self.lower, self.upper)

    def limit(self, origin: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """X/Y (n, 2) no farther than the largest step per axis from origin (n, 2)."""
        lim = self.max_step_deg
        return origin + np.clip(xy - origin, -lim, lim)

    def on_estimate(self, origin: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Where a dwell on the estimate xy (n, 2) goes: within the step from origin and the limits."""
        return self.clamp(self.limit(origin, xy))

    def scan_points(self, centre: np.ndarray, radius_deg: np.ndarray, rotation_deg: np.ndarray | float = 0.0
                    ) -> np.ndarray:
        """The three scan points (n, 3, 2) on circles of radius_deg (n,) around centre X/Y (n, 2),
        the pattern turned by rotation_deg (n,), each within the mount's limits; a plan scans the
        first n_scans of them."""
        uv = scan_offsets_uv(radius_deg)                                        # (n, 3, 2)
        a = np.radians(np.asarray(rotation_deg, dtype=float))[..., None]
        u = uv[..., 0] * np.cos(a) - uv[..., 1] * np.sin(a)
        v = uv[..., 0] * np.sin(a) + uv[..., 1] * np.cos(a)
        x, y = coords.from_local_offsets(centre[:, None, 0], centre[:, None, 1], u, v)
        return self.clamp(np.stack([x, y], axis=-1))


def reaims(n_scans):
    """The dwells of a step on the estimate after the aim dwell: one for each point not scanned."""
    return SCAN_POINTS - n_scans
