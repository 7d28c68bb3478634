"""What the mount refuses to do: directions its axes cannot take and the elevation mask.

Pure functions of the configuration, so they are tested without a network;
a rejected command never reaches the driver.
"""

from __future__ import annotations

import math

from shared.physics import coords
from shared.config import SiteConfig
from shared.protocol.messages import MountGoto, Unreachable
from shared.physics.mount_geometry import AxisPair, Geometry, OutOfReach


class Rejected(ValueError):
    """A command the mount will not carry out; the text is the reason sent back, with what else the
    reply carries (a MountFaulted: why the mount is in FAULT)."""

    def __init__(self, reason: str, data=None):
        super().__init__(reason)
        self.data = data


def resolve_target(cmd: MountGoto) -> tuple[float, float]:
    """X/Y of a goto, whichever pair it was given in."""
    if cmd.x_deg is not None:
        return float(cmd.x_deg), float(cmd.y_deg)
    return tuple(float(v) for v in coords.azel_to_xy(cmd.az_deg, cmd.el_deg))  # type: ignore[return-value]


def check_position(x: float, y: float, geometry: Geometry, site: SiteConfig, *, near: AxisPair | None = None,
                   is_stow: bool = False) -> AxisPair:
    """The axis angles that point at X/Y, or Rejected with the reason the dish may not go there (with
    Unreachable where the direction is out of reach, which a tracker waits out)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise Rejected(f"position ({x}, {y}) is not finite")
    try:
        axes = geometry.to_axes(x, y, near)
    except OutOfReach as exc:
        raise Rejected(str(exc), Unreachable()) from None
    el = coords.elevation_of_xy(x, y)
    if not is_stow and el < site.elevation_limit_deg:
        raise Rejected(f"elevation {el:.3f} deg of ({x:.4f}, {y:.4f}) is below the limit "
                       f"{site.elevation_limit_deg} deg", Unreachable())
    return axes


def check_axes(axes: AxisPair, geometry: Geometry) -> AxisPair:
    """Axis angles given directly (a stow position): refused where the axes may not go."""
    a, b = axes
    if not (math.isfinite(a) and math.isfinite(b)):
        raise Rejected(f"axes ({a}, {b}) are not finite")
    x, y = geometry.to_sky(a, b)
    try:
        # The keyhole guards tracking through the zenith; a stow may park there.
        if geometry.name == "azel":
            (a_min, b_min), (a_max, b_max) = geometry.axis_limits
            if not (a_min <= a <= a_max and b_min <= b <= b_max):
                raise OutOfReach(f"stow ({a}, {b}) is outside the axis limits")
        else:
            geometry.to_axes(float(x), float(y))
    except OutOfReach as exc:
        raise Rejected(str(exc)) from None
    return a, b


def within_deadband(x: float, y: float, cx: float, cy: float, deadband_deg: float) -> bool:
    return abs(x - cx) < deadband_deg and abs(y - cy) < deadband_deg
