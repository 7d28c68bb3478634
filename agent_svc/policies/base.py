"""What a tracking policy sees and decides, independent of the bus.

A step has a fixed number of dwells: SCAN_POINTS scan dwells and one aim dwell
in the paper's protocol (section 2.3).  Each step the session scans the first
`n_scans` points of the three-point circle around `scan_plan`'s centre (three,
the paper's protocol, unless the policy asks for fewer), then asks `aim` where
to point; the aim is clamped to the largest displacement per step before the
dish goes there.  The dwells the policy did not scan go on its best estimate:
after the aim dwell the session re-aims at `aim_at(t)` for each of them, so the
step takes as many moves and dwells as the paper's, whatever the allocation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from shared.physics.observation import SCAN_ANGLES_DEG
from shared.physics.snr import doubted


@dataclass(frozen=True)
class Dwell:
    """One measurement: where the encoders say the dish was, the SNR, and when."""

    x_deg: float
    y_deg: float
    snr_linear: float
    snr_db: float
    t: float  # mid-time of the dwell
    quality: float = 1.0  # the receiver's RFI verdict (sdr.snr quality): 1 clean, 0 unusable


SCAN_POINTS = len(SCAN_ANGLES_DEG)  # the paper's scan: three points on a circle; a step is these and one aim dwell


@dataclass(frozen=True)
class ScanPlan:
    """Where this step scans: the circle's centre and radius, how many of its points (0 to
    SCAN_POINTS: the rest of the step's dwells go on the estimate) and the pattern's rotation."""

    x_deg: float
    y_deg: float
    radius_deg: float
    n_scans: int = SCAN_POINTS
    rotation_deg: float = 0.0


@dataclass(frozen=True)
class StepInput:
    scans: Sequence[Dwell]                       # this step's, as many as the plan asked for
    previous_aim: Dwell | None                   # the last dwell on the estimate, before these scans
    t_aim: float                                 # expected mid-time of the coming aim dwell
    ephemeris_xy: tuple[float, float] | None     # the ephemeris at t_aim, where known
    beamwidth_deg: float
    previous_aims: Sequence[Dwell] = ()          # every dwell on the estimate in the last step (the last
                                                 # of them is previous_aim): one in the paper's protocol


class Policy(Protocol):
    name: str
    needs_ephemeris: bool
    max_scan_radius_deg: float  # the widest scan it may ask for (the elevation margin it needs)

    def reset(self, x_deg: float, y_deg: float, t: float, velocity: tuple[float, float] = (0.0, 0.0)) -> None:
        """Start (or restart) tracking from an initial estimate of the target (and its X/Y rate, deg/s)."""

    def scan_plan(self, t_scan: float) -> ScanPlan: ...

    def aim(self, step: StepInput) -> tuple[float, float]: ...

    # Optional: aim_at(t) -> (x, y), where the estimate will be at t, for the dwells of a step that
    # the plan did not scan (without it they stay on the aim); observe_aims(dwells), the step's dwells
    # on the estimate once they are measured, before the next scan_plan.

    def estimate(self) -> tuple[float, float]:
        """The current estimate of the target (for the record)."""


def step_arrays(dwells: Sequence[Dwell]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One dish's dwells as a batch of one: X/Y (1, m, 2), linear SNR (1, m; NaN for a dwell the
    receiver's RFI flags doubt, shared.physics.snr.doubted), mid-times (1, m)."""
    snr = doubted(np.array([d.snr_linear for d in dwells], dtype=float), np.array([d.quality for d in dwells]))
    return (np.array([(d.x_deg, d.y_deg) for d in dwells], dtype=float).reshape(1, -1, 2),
            snr.reshape(1, -1), np.array([d.t for d in dwells], dtype=float).reshape(1, -1))


class OneTracker:
    """The live policy of a tracker that exists once, for n dishes: its n = 1 view.  The batch
    takes arrays with the dish axis leading; this takes and gives a live step's floats."""

    def __init__(self, batch):
        self.batch = batch
        self.max_scan_radius_deg = batch.settings.scan_radius_deg

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        self.batch.reset(np.array([[x_deg, y_deg]], dtype=float), np.array([t], dtype=float),
                         np.array([velocity], dtype=float))

    def aim(self, step: StepInput) -> tuple[float, float]:
        x, y = self.batch.aim_step(step)[0]
        return float(x), float(y)

    def estimate(self) -> tuple[float, float]:
        x, y = self.batch.estimate()[0]
        return float(x), float(y)
