"""The axes a mount turns, and how they map onto the sky.

Everything above the mount (the agent's scan circles, the ephemeris, the
messages) speaks the sky frame of the X-over-Y mount (shared/physics/coords.py): X/Y
is a direction, whatever the dish's axes.  A geometry turns a direction into
the two axis angles the hardware is driven to, and back, and says which axis
angles the hardware may take:

- ``xy``: the paper's X-over-Y mount.  The axes are X and Y themselves, with
  a soft limit per axis.  No keyhole at the zenith (its singularities sit on
  the east and west horizon).
- ``azel``: an Az/El mount, as every Hamlib rotator is.  Azimuth may run past
  a full turn (the cable wrap: e.g. 0 to 450 deg), so a direction has one or
  two azimuths; the one nearest the current azimuth is taken, so the dish
  never unwinds through the cable while tracking.  Near the zenith an Az/El
  mount must turn its azimuth at 1/cos(El) times the sky rate: the keyhole
  (``keyhole_deg`` around the zenith) is refused, as the elevation limits are.
  A rotator whose elevation runs past 90 deg (``el_max_deg`` up to 180, as
  Yaesu's G-5400/5600 and most satellite rotators) also reaches a direction
  "flipped", over the top: azimuth + 180 deg and elevation 180 - El.  The
  solution nearest the dish on both axes is taken, so a pass near the zenith
  is followed over the top on the elevation axis instead of swinging the
  azimuth half a turn: Gpredict's flip mode, chosen move by move.

Pure functions of the configuration: the mount service checks every command
with them and the simulator moves its axes with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.physics import coords

AxisPair = tuple[float, float]


class OutOfReach(ValueError):
    """A direction the mount's axes cannot take; the text says why."""


@dataclass(frozen=True)
class XYGeometry:
    x_min_deg: float = -85.0
    x_max_deg: float = 85.0
    y_min_deg: float = -85.0
    y_max_deg: float = 85.0
    name: str = "xy"

    def to_axes(self, x_deg: float, y_deg: float, near: AxisPair | None = None) -> AxisPair:
        """Axis angles that point at X/Y; raises OutOfReach outside the soft limits."""
        if not self.x_min_deg <= x_deg <= self.x_max_deg:
            raise OutOfReach(f"x = {x_deg:.4f} deg is outside the soft limits [{self.x_min_deg}, {self.x_max_deg}]")
        if not self.y_min_deg <= y_deg <= self.y_max_deg:
            raise OutOfReach(f"y = {y_deg:.4f} deg is outside the soft limits [{self.y_min_deg}, {self.y_max_deg}]")
        return x_deg, y_deg

    @property
    def axis_limits(self) -> tuple[AxisPair, AxisPair]:
        """The lowest and the highest angle of each axis."""
        return (self.x_min_deg, self.y_min_deg), (self.x_max_deg, self.y_max_deg)

    def to_sky(self, a_deg, b_deg):
        """X/Y of axis angles (numpy arrays too)."""
        return a_deg, b_deg


@dataclass(frozen=True)
class AzElGeometry:
    az_min_deg: float = 0.0
    az_max_deg: float = 450.0
    el_min_deg: float = 0.0
    el_max_deg: float = 90.0
    keyhole_deg: float = 1.0
    name: str = "azel"

    def to_axes(self, x_deg: float, y_deg: float, near: AxisPair | None = None) -> AxisPair:
        """Az/El axes that point at X/Y: of the solutions within the limits (the wrap's turns, and
        flipped over the top where el_max_deg allows), the one nearest `near` on both axes (on the
        azimuth alone where near's elevation is NaN: a turn of the wrap asked for), else the
        lowest azimuth, unflipped."""
        az, el = coords.xy_to_azel(x_deg, y_deg)
        az, el = float(az), float(el)
        if el > 90.0 - self.keyhole_deg:
            raise OutOfReach(f"elevation {el:.3f} deg is in the zenith keyhole (above {90.0 - self.keyhole_deg:g} deg)")
        if not self.el_min_deg <= el <= self.el_max_deg:
            raise OutOfReach(f"elevation {el:.3f} deg is outside the limits [{self.el_min_deg}, {self.el_max_deg}]")
        choices = self._solutions(az, el)
        if not choices:
            raise OutOfReach(f"azimuth {az:.3f} deg is outside the cable limits [{self.az_min_deg}, {self.az_max_deg}]")
        if near is None or not math.isfinite(near[0]):
            return min(choices, key=lambda c: (c[1] > 90.0, c[0]))
        ref_el = near[1] if math.isfinite(near[1]) else None
        return min(choices, key=lambda c: (max(abs(c[0] - near[0]), abs(c[1] - ref_el) if ref_el is not None else 0.0),
                                           abs(c[0] - near[0]), c[1] > 90.0, c[0]))

    def _solutions(self, az: float, el: float) -> list[AxisPair]:
        """Every (azimuth, elevation) of the axes that points at az/el within the limits."""
        out = [(az + 360.0 * k, el) for k in range(-2, 3) if self.az_min_deg <= az + 360.0 * k <= self.az_max_deg]
        if 180.0 - el <= self.el_max_deg and el < 90.0:  # over the top
            out += [(az + 180.0 + 360.0 * k, 180.0 - el) for k in range(-2, 2)
                    if self.az_min_deg <= az + 180.0 + 360.0 * k <= self.az_max_deg]
        return out

    @property
    def axis_limits(self) -> tuple[AxisPair, AxisPair]:
        """The lowest and the highest angle of each axis: the cable wrap's, and the elevation's."""
        return (self.az_min_deg, self.el_min_deg), (self.az_max_deg, self.el_max_deg)

    def to_sky(self, a_deg, b_deg):
        return coords.azel_to_xy(a_deg, b_deg)


Geometry = XYGeometry | AzElGeometry


def geometry_of(mount) -> Geometry:
    """The geometry a [mount] section declares (shared.config.MountConfig)."""
    if mount.geometry == "azel":
        return AzElGeometry(mount.az_min_deg, mount.az_max_deg, mount.el_min_deg, mount.el_max_deg, mount.keyhole_deg)
    return XYGeometry(mount.x_min_deg, mount.x_max_deg, mount.y_min_deg, mount.y_max_deg)
