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


def slew_seconds(delta_xy, rates_deg_s) -> np.ndarray:
    """The servo law: a move of delta_xy (..., 2) deg takes the slower axis' travel over its rate
    (rates_deg_s: (2,) deg/s, or one rate for both).  TimingModel times the dish's moves with it,
    and conscan's move-time model (agent_svc/policies/move_time.py) learns its own rate for it."""
    return np.max(np.abs(np.asarray(delta_xy, dtype=float)) / np.asarray(rates_deg_s, dtype=float), axis=-1)


def slew_time(start_xy, end_xy, rates: AxisRates) -> float:
    return float(slew_seconds(np.asarray(end_xy, dtype=float) - np.asarray(start_xy, dtype=float),
                              (rates.x_deg_s, rates.y_deg_s)))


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

    def move_durations(self, start_xy: np.ndarray, end_xy: np.ndarray, rates_deg_s, servo: np.ndarray | None = None,
                       deadband_deg: float = 0.0) -> np.ndarray:
        """Move times (n,) of n dishes from start_xy to end_xy (n, 2) at axis rates (2,) deg/s.
        servo (n,) bool: the dishes in servo timing (default: all or none, as the configuration's
        timing says); deadband_deg: a servo-timed move within it on both axes is none (the mount
        does not drive)."""
        d = np.abs(np.asarray(end_xy, dtype=float) - np.asarray(start_xy, dtype=float))
        need = slew_seconds(d, rates_deg_s)
        servo_s = need + np.where(need > 0, self.cfg.settle_s, 0.0)
        if deadband_deg > 0:
            servo_s = np.where(np.all(d < deadband_deg, axis=-1), 0.0, servo_s)
        # The paper's step: its moves share the moving period.  A long slew (acquisition, stow) is not
        # part of a step and takes what the axes need.
        far = np.max(d, axis=-1) > self.cfg.paper_slew_deg
        paper_s = np.where(far, need, self.cfg.moving_period_s / self.cfg.moves_per_step)
        if servo is None:
            servo = np.full(need.shape, self.cfg.timing == "servo")
        return np.where(servo, servo_s, paper_s)

    def move_duration(self, start_xy, end_xy, rates: AxisRates) -> float:
        """One dish's move time (s)."""
        return float(self.move_durations(np.asarray(start_xy, dtype=float)[None], np.asarray(end_xy, dtype=float)[None],
                                         (rates.x_deg_s, rates.y_deg_s))[0])

    def dwell_duration(self, requested_s: float) -> float:
        return float(requested_s)
