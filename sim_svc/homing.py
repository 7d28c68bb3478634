"""The paper's zenith calibration, as the simulated mount carries it out (docs/OPERATIONS.md "Homing").

Each axis has an absolute encoder (1:1, coarse: one count is 0.18 deg) and an
incremental one (1:360 of that count, 0.0005 deg).  At power-up the incremental
count is arbitrary, so the axis angle is known only to the absolute encoder's
0.18 deg.  Homing, per axis:

1. rotate until the absolute encoder reads its midpoint count (the count whose
   span holds the zenith: the encoder was mounted so);
2. advance in micro-steps, in the direction that increases the reading, until
   the absolute encoder increments: the axis now sits on that count's edge,
   known to one micro-step;
3. back off the calibrated number of micro-steps (found once, at
   installation, by stepping until a plumb line from the upper feed horn met
   its mark at the lower one): the dish points at the zenith;
4. reset the incremental count to zero there.

Pure functions of the true axis angle, so the procedure is tested on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ABS_COUNT_DEG = 0.18   # one count of the absolute encoder (1:1)
MICROSTEP_DEG = 0.0005  # one count of the incremental encoder (1:360 of an absolute count)
SEEK_RATE_DEG_S = 0.01  # micro-stepping speed while looking for the edge


@dataclass(frozen=True)
class AxisInstall:
    """Where the absolute encoder's midpoint edge sits above the true zero (a property of the
    installation), and the back-off count the plumb line calibrated."""

    edge_above_zero_deg: float

    @property
    def backoff_steps(self) -> int:
        return round(self.edge_above_zero_deg / MICROSTEP_DEG)


# The simulated dish's two axes (arbitrary, within one absolute count as on a real mount).
SIM_AXES = (AxisInstall(0.0731), AxisInstall(0.1123))


@dataclass(frozen=True)
class HomingRun:
    final_deg: float   # true axis angle at the end (the zenith, to a micro-step)
    seconds: float     # how long the procedure took
    steps: int         # micro-steps taken looking for the edge


def absolute_count(true_deg: float, install: AxisInstall) -> int:
    """The absolute encoder's reading, counted from its midpoint count (0 holds the zenith)."""
    return math.floor((true_deg - install.edge_above_zero_deg) / ABS_COUNT_DEG) + 1


def home_axis(true_deg: float, install: AxisInstall, slew_rate_deg_s: float) -> HomingRun:
    """Run the four steps from the true angle `true_deg`; the incremental count plays no part."""
    # 1. To the midpoint count: aim at its centre, as the coarse reading allows.
    count = absolute_count(true_deg, install)
    centre = install.edge_above_zero_deg - 0.5 * ABS_COUNT_DEG
    at = true_deg if count == 0 else centre
    seconds = abs(at - true_deg) / slew_rate_deg_s
    # 2. Micro-step up until the reading increments.
    steps = 0
    while absolute_count(at, install) == 0:
        at += MICROSTEP_DEG
        steps += 1
    seconds += steps * MICROSTEP_DEG / SEEK_RATE_DEG_S
    # 3. Back off the calibrated count.
    at -= install.backoff_steps * MICROSTEP_DEG
    seconds += install.backoff_steps * MICROSTEP_DEG / SEEK_RATE_DEG_S
    return HomingRun(at, seconds, steps)
