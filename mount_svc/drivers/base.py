"""The interface every mount driver implements (the sim driver is one of them).

Drivers speak the mount's own axes (shared/physics/mount_geometry.py): X and Y on the paper's
X-over-Y mount, azimuth and elevation on an Az/El mount; the mount core converts to and
from the sky frame, so a driver knows nothing of scan circles or targets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


class DriverError(RuntimeError):
    """The hardware did not do what was asked (a servo fault, a rotator's error code)."""


class LinkDown(DriverError):
    """The hardware did not answer at all (link down, controller gone): the mount retries it."""


@dataclass(frozen=True)
class DriverPose:
    t: float           # hardware time of the reading (UTC, or the sim clock)
    axis1_deg: float   # encoder readings: X, or azimuth (with its cable wrap)
    axis2_deg: float   # Y, or elevation
    stopped: bool = False  # a motion cut short by stop()


class MountDriver(Protocol):
    # Whether goto takes `drift`: after arriving, keep the axes moving at these rates (deg/s) until
    # the next motion or a stop, so that a dwell follows a moving target.  A driver without it is
    # called without drift, and its dish holds still after each move.
    follows_drift: bool

    def goto(self, axis1_deg: float, axis2_deg: float, rate1_deg_s: float, rate2_deg_s: float,
             drift: tuple[float, float] | None = None) -> DriverPose:
        """Drive both axes at no more than the given rates; return on arrival (or stop)."""

    def stop(self) -> None:
        """Halt the axes now; may be called from another thread during goto()."""

    def read(self) -> DriverPose:
        """The current encoder reading."""

    def home(self) -> DriverPose | None:
        """Find the axes' zero (the paper's zenith calibration); None where the hardware homes itself."""

    def close(self) -> None: ...
