"""Per-axis servo model and the two timing models of a step (DESIGN section 2).

Each axis slews at its own maximum rate, independently; a move ends when the
slower axis arrives.  In `paper` timing a move takes its share of the step's
moving period (Table 4: 10 s shared by the step's moves) and a dwell its
share of the measuring period.  Moves longer than `paper_slew_deg` on an axis (acquisition slews, stow)
are not part of a step and take what the axes need.  In `servo` timing every
move takes what the axes need, plus settling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config import SimConfig


@dataclass(frozen=True)
class AxisRates:
    x_deg_s: float
    y_deg_s: float

    def limit(self, other: "AxisRates") -> "AxisRates":
        return AxisRates(min(self.x_deg_s, other.x_deg_s), min(self.y_deg_s, other.y_deg_s))


def slew_time(start_xy, end_xy, rates: AxisRates) -> float:
    dx, dy = np.abs(np.asarray(end_xy, dtype=float) - np.asarray(start_xy, dtype=float))
    return float(max(dx / rates.x_deg_s, dy / rates.y_deg_s))


def position_at(start_xy, end_xy, rates: AxisRates, elapsed_s: float) -> np.ndarray:
    """Axis positions elapsed_s into a slew (each axis at its rate, then holding)."""
    start = np.asarray(start_xy, dtype=float)
    end = np.asarray(end_xy, dtype=float)
    step = np.array([rates.x_deg_s, rates.y_deg_s]) * max(elapsed_s, 0.0)
    delta = end - start
    return start + np.sign(delta) * np.minimum(np.abs(delta), step)


@dataclass(frozen=True)
class TimingModel:
    cfg: SimConfig

    @property
    def servo_rates(self) -> AxisRates:
        return AxisRates(*self.cfg.servo_rates)

    def move_duration(self, start_xy, end_xy, rates: AxisRates) -> float:
        need = slew_time(start_xy, end_xy, rates)
        if self.cfg.timing == "paper":
            # The paper's step: its moves share the moving period.  A long slew (acquisition,
            # stow) is not part of a step and takes what the axes need.
            far = np.max(np.abs(np.asarray(end_xy, float) - np.asarray(start_xy, float))) > self.cfg.paper_slew_deg
            return need if far else self.cfg.moving_period_s / self.cfg.moves_per_step
        return need + (self.cfg.settle_s if need > 0 else 0.0)

    def dwell_duration(self, requested_s: float) -> float:
        return float(requested_s)
