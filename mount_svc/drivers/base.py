"""The interface every mount driver implements (the sim driver is one of them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


class DriverError(RuntimeError):
    """The hardware did not do what was asked (link down, servo fault)."""


@dataclass(frozen=True)
class DriverPose:
    t: float           # hardware time of the reading (UTC, or the sim clock)
    x_deg: float       # encoder readings
    y_deg: float
    stopped: bool = False  # a motion cut short by stop()


class MountDriver(Protocol):
    def goto(self, x_deg: float, y_deg: float, rate_x_deg_s: float, rate_y_deg_s: float) -> DriverPose:
        """Drive both axes to X/Y at no more than the given rates; return on arrival (or stop)."""

    def stop(self) -> None:
        """Halt the axes now; may be called from another thread during goto()."""

    def read(self) -> DriverPose:
        """The current encoder reading."""

    def close(self) -> None: ...
