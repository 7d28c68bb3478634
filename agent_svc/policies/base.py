"""What a tracking policy sees and decides, independent of the bus.

Each step the session scans three points on a circle around `scan_plan`'s
centre, then asks `aim` where to point; the aim is clamped to the largest
displacement per step before the dish goes there (paper section 2.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence


@dataclass(frozen=True)
class Dwell:
    """One measurement: where the encoders say the dish was, the SNR, and when."""

    x_deg: float
    y_deg: float
    snr_linear: float
    snr_db: float
    t: float  # mid-time of the dwell


@dataclass(frozen=True)
class ScanPlan:
    x_deg: float
    y_deg: float
    radius_deg: float


@dataclass(frozen=True)
class StepInput:
    scans: Sequence[Dwell]
    previous_aim: Dwell | None
    t_aim: float                                 # expected mid-time of the coming aim dwell
    ephemeris_xy: tuple[float, float] | None     # the ephemeris at t_aim, where known
    beamwidth_deg: float


class Policy(Protocol):
    name: str
    needs_ephemeris: bool
    max_scan_radius_deg: float  # the widest scan it may ask for (the elevation margin it needs)

    def reset(self, x_deg: float, y_deg: float, t: float, velocity: tuple[float, float] = (0.0, 0.0)) -> None:
        """Start (or restart) tracking from an initial estimate of the target (and its X/Y rate, deg/s)."""

    def scan_plan(self, t_scan: float) -> ScanPlan: ...

    def aim(self, step: StepInput) -> tuple[float, float]: ...

    def estimate(self) -> tuple[float, float]:
        """The current estimate of the target (for the record)."""
