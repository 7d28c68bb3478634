"""What the mount refuses to do: soft limits per axis and the elevation mask.

Pure functions of the configuration, so they are tested without a network;
a rejected command never reaches the driver.
"""

from __future__ import annotations

import math

from shared import coords
from shared.config import MountConfig, SiteConfig
from shared.messages import MountGoto


class Rejected(ValueError):
    """A command the mount will not carry out; the text is the reason sent back."""


def resolve_target(cmd: MountGoto) -> tuple[float, float]:
    """X/Y of a goto, whichever pair it was given in."""
    if cmd.x_deg is not None:
        return float(cmd.x_deg), float(cmd.y_deg)
    return tuple(float(v) for v in coords.azel_to_xy(cmd.az_deg, cmd.el_deg))  # type: ignore[return-value]


def check_position(x: float, y: float, mount: MountConfig, site: SiteConfig, *, is_stow: bool = False) -> None:
    """Raise Rejected with the reason if X/Y is not a position the dish may go to."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise Rejected(f"position ({x}, {y}) is not finite")
    if not mount.x_min_deg <= x <= mount.x_max_deg:
        raise Rejected(f"x = {x:.4f} deg is outside the soft limits [{mount.x_min_deg}, {mount.x_max_deg}]")
    if not mount.y_min_deg <= y <= mount.y_max_deg:
        raise Rejected(f"y = {y:.4f} deg is outside the soft limits [{mount.y_min_deg}, {mount.y_max_deg}]")
    el = coords.elevation_of_xy(x, y)
    if not is_stow and el < site.elevation_limit_deg:
        raise Rejected(f"elevation {el:.3f} deg of ({x:.4f}, {y:.4f}) is below the limit "
                       f"{site.elevation_limit_deg} deg")


def within_deadband(x: float, y: float, cx: float, cy: float, deadband_deg: float) -> bool:
    return abs(x - cx) < deadband_deg and abs(y - cy) < deadband_deg
