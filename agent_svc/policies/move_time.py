"""How long the dish takes to move, learned from the dwells themselves: seconds per degree.

Under the paper's timing every move of a step takes the same time, whatever its length.  A real
dish (and the simulator's servo timing) slews at its axes' rates: a move takes its longer axis'
travel over that axis' rate, plus settling.  A tracker that widens its scan then also lengthens
its step, and the lead from the scans to the aim over which its estimate goes stale: at 0.1
deg/s a scan of radius 0.5 deg adds about 14 s to that lead.  conscan prices it when it chooses
the radius (conscan.py), from what this module learns.

The time between two dwells is the dwell's length and settling (the same for every move) plus
the travel over the rate, so a line through (travel, time between) over consecutive dwells has
the seconds per degree as its slope.  A scan step gives two such pairs, the moves between its
scan points: real moves, back to back (the move to the first one may follow a pause, the step's
planning, and is left out).  Their travel differs with the pattern's orientation on the axes and
with the radius from step to step, which is what the line needs.  The fit keeps exponentially
forgetting sums of them, per tracker.  Under the paper's timing every pair has the same time and
the slope is zero, so nothing changes there.

Every function takes n trackers along the leading axis (the scalar tracker passes n = 1).
The law is the simulator's and the training env's (shared/physics/servo.py `slew_seconds`, which
TimingModel times moves with), with one rate for both axes, learned: travel is the larger axis'
|dX| or |dY| (deg), exact for equal axis rates (the shipped mounts' 0.1 deg/s on both); for
unequal ones the slope is an average over the directions the moves took.
"""

from __future__ import annotations

import math

import numpy as np

from shared.physics.servo import slew_seconds

MOVE_MEMORY = 0.1        # the sums' forgetting per scan step
MIN_S_PER_DEG = 1e-3     # a slope below this is no slope (1000 deg/s; float noise of the clock is ~1e-7)
SUMS = 5                 # weight, travel, time, travel^2, travel x time
# The lead from the scans' mean time to the aim covers, per unit of a chord between scan points,
# two thirds of the second chord, one third of the first, and the way back to the centre (a radius,
# which is a chord / sqrt 3): (2 + 1) / 3 + 1 / sqrt 3 chords.
LEAD_CHORDS = 1.0 + 1.0 / math.sqrt(3.0)


def fresh_sums(n: int) -> np.ndarray:
    return np.zeros((n, SUMS))


def travel_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The larger axis' travel (deg) between X/Y positions a and b (..., 2): the servo law's
    (shared/physics/servo.py) at 1 deg/s, so that the seconds per degree learned here are the
    inverse of the rate that law moves the dish at."""
    return slew_seconds(b - a, 1.0)


def fold_moves(sums: np.ndarray, xy: np.ndarray, t: np.ndarray, made: np.ndarray) -> np.ndarray:
    """sums (n, 5) with the moves between consecutive dwells folded in: positions xy (n, m, 2) and
    mid-times t (n, m) in the order they were made, made (n, m) those that were (a run from the
    first).  A row with fewer than two dwells keeps its sums as they were (not even forgotten)."""
    d = travel_deg(xy[:, :-1], xy[:, 1:])
    dt = t[:, 1:] - t[:, :-1]
    # A pair without time between (dwells at one instant, which no dish makes) says nothing of moving.
    with np.errstate(invalid="ignore"):
        pair = made[:, :-1] & made[:, 1:] & np.isfinite(d) & np.isfinite(dt) & (dt > 0)
    d, dt = np.where(pair, d, 0.0), np.where(pair, dt, 0.0)
    step = np.stack([pair.sum(axis=1), d.sum(axis=1), dt.sum(axis=1), (d * d).sum(axis=1), (d * dt).sum(axis=1)], -1)
    folded = (1.0 - MOVE_MEMORY) * sums + step
    return np.where(pair.any(axis=1)[:, None], folded, sums)


def seconds_per_degree(sums: np.ndarray) -> np.ndarray:
    """The slope (n,) of time against travel: 0 where the moves' lengths do not vary enough to tell,
    or it is below MIN_S_PER_DEG (the paper's timing), never negative."""
    w, sd, st, sdd, sdt = sums.T
    spread = w * sdd - sd * sd
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (w * sdt - sd * st) / spread
    enough = (w >= 3) & (spread > 1e-6 * np.maximum(w * w, 1.0))
    slope = np.where(enough & np.isfinite(slope), slope, 0.0)
    return np.where(slope >= MIN_S_PER_DEG, slope, 0.0)


def lead_per_radius(sums: np.ndarray, scan_xy: np.ndarray, radius_deg: np.ndarray) -> np.ndarray:
    """Seconds (n,) the scans-to-aim lead grows per degree of scan radius: the slope times the travel
    that the lead covers per degree of radius, from this step's three scan points (n, 3, 2) at
    radius_deg (n,); 0 where the radius is not positive or the slope is 0."""
    chords = travel_deg(scan_xy[:, :-1], scan_xy[:, 1:]).mean(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per = seconds_per_degree(sums) * LEAD_CHORDS * chords / radius_deg
    return np.where((radius_deg > 0) & np.isfinite(per), per, 0.0)
