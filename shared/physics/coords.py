"""Mount coordinates of the X-over-Y dish and their conversion to Az/El.

Convention (see docs/ARCHITECTURE.md and the paper notes): Az is measured
from north through east, El from the horizon, all angles in degrees.

    X (secondary axis, east-west motion)  = asin( sin(Az) * cos(El) )
    Y (primary axis, north-south motion)  = atan2( cos(Az) * cos(El), sin(El) )

The paper's Eq. 1-2 print these two labels swapped; this convention is the one
that reproduces its measured Thaicom-4 pointing (x = 21.86, y = -16.28).
Zenith is (0, 0).  A direction's unit vector in east-north-up is

    (sin X, cos X sin Y, cos X cos Y)

so Y rotates the beam in the north-south (meridian) plane and X tilts it out
of that plane towards the east.  Every function accepts scalars or numpy
arrays.
"""

from __future__ import annotations

import math

import numpy as np

ArrayLike = float | np.ndarray


def azel_to_enu(az_deg: ArrayLike, el_deg: ArrayLike) -> np.ndarray:
    """Unit vector(s) (east, north, up), shape (..., 3)."""
    az = np.radians(az_deg)
    el = np.radians(el_deg)
    return np.stack(
        [np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], axis=-1
    )


def hadec_to_enu(ha_deg: ArrayLike, dec_deg: ArrayLike, lat_deg: float) -> np.ndarray:
    """Unit vector(s) (east, north, up) of hour angle / declination seen from latitude lat.

    Geometry only (no refraction, precession or aberration): the shape of a sidereal
    source's path, used by the training environment to draw sources anywhere on the sky.
    """
    h, d, p = np.radians(ha_deg), np.radians(dec_deg), math.radians(lat_deg)
    return np.stack([-np.cos(d) * np.sin(h),
                     math.cos(p) * np.sin(d) - math.sin(p) * np.cos(d) * np.cos(h),
                     math.sin(p) * np.sin(d) + math.cos(p) * np.cos(d) * np.cos(h)], axis=-1)


def hadec_to_xy(ha_deg: ArrayLike, dec_deg: ArrayLike, lat_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Mount X/Y (deg) of hour angle / declination seen from latitude lat: enu_to_xy(hadec_to_enu(...)),
    by component (the training env asks it of every sidereal target at every dwell)."""
    h, d, p = np.radians(ha_deg), np.radians(dec_deg), math.radians(lat_deg)
    cd, ch = np.cos(d), np.cos(h)
    e = -cd * np.sin(h)
    n = math.cos(p) * np.sin(d) - math.sin(p) * cd * ch
    u = math.sin(p) * np.sin(d) + math.cos(p) * cd * ch
    return np.degrees(np.arcsin(np.clip(e, -1.0, 1.0))), np.degrees(np.arctan2(n, u))


def xy_to_enu(x_deg: ArrayLike, y_deg: ArrayLike) -> np.ndarray:
    """Unit vector(s) (east, north, up) of mount position X/Y, shape (..., 3)."""
    x = np.radians(x_deg)
    y = np.radians(y_deg)
    return np.stack([np.sin(x), np.cos(x) * np.sin(y), np.cos(x) * np.cos(y)], axis=-1)


def enu_to_xy(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=float)
    e, n, u = v[..., 0], v[..., 1], v[..., 2]
    x = np.degrees(np.arcsin(np.clip(e, -1.0, 1.0)))
    y = np.degrees(np.arctan2(n, u))
    return x, y


def enu_to_azel(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=float)
    e, n, u = v[..., 0], v[..., 1], v[..., 2]
    az = np.degrees(np.arctan2(e, n)) % 360.0
    el = np.degrees(np.arcsin(np.clip(u, -1.0, 1.0)))
    return az, el


def azel_to_xy(az_deg: ArrayLike, el_deg: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """Az/El (deg) to mount X/Y (deg)."""
    x, y = enu_to_xy(azel_to_enu(az_deg, el_deg))
    return _scalar(x), _scalar(y)


def xy_to_azel(x_deg: ArrayLike, y_deg: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """Mount X/Y (deg) to Az/El (deg).  At zenith Az is undefined; 0 is returned."""
    az, el = enu_to_azel(xy_to_enu(x_deg, y_deg))
    return _scalar(az), _scalar(el)


def elevation_of_xy(x_deg: ArrayLike, y_deg: ArrayLike) -> ArrayLike:
    """Elevation (deg) of the direction a mount position X/Y points at."""
    return _scalar(np.degrees(np.arcsin(np.clip(
        np.cos(np.radians(x_deg)) * np.cos(np.radians(y_deg)), -1.0, 1.0))))


def separation_deg(x1: ArrayLike, y1: ArrayLike, x2: ArrayLike, y2: ArrayLike) -> ArrayLike:
    """Great-circle angle (deg) between two mount positions.

    This is the physical angle between two beam directions; it is what the
    beam pattern sees and what the pointing error is measured in.  Near X = 0
    it equals the X/Y Cartesian distance; elsewhere a step in Y is worth
    cos(X) degrees on the sky.
    """
    # The two directions' unit vectors (xy_to_enu's), by component: np.cross and np.stack on small
    # arrays cost more than the arithmetic (the training env measures every dwell with this).
    x1, y1, x2, y2 = (np.radians(v) for v in (x1, y1, x2, y2))
    c1, c2 = np.cos(x1), np.cos(x2)
    a0, a1, a2 = np.sin(x1), c1 * np.sin(y1), c1 * np.cos(y1)
    b0, b1, b2 = np.sin(x2), c2 * np.sin(y2), c2 * np.cos(y2)
    k0, k1, k2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    # atan2 of |a x b| and a.b is accurate for tiny angles, unlike acos.
    cross = np.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
    dot = a0 * b0 + a1 * b1 + a2 * b2
    return _scalar(np.degrees(np.arctan2(cross, dot)))


def _tangent_basis(x0: ArrayLike, y0: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors at (x0, y0), shape (..., 3): the direction, and the local X and Y directions."""
    x, y = np.radians(x0), np.radians(y0)
    d0 = np.stack([np.sin(x), np.cos(x) * np.sin(y), np.cos(x) * np.cos(y)], axis=-1)
    e_u = np.stack([np.cos(x), -np.sin(x) * np.sin(y), -np.sin(x) * np.cos(y)], axis=-1)  # d/dX
    e_v = np.stack([np.zeros_like(y), np.cos(y), -np.sin(y)], axis=-1)                   # d/dY / cos X
    return d0, e_u, e_v


def local_offsets(x0: ArrayLike, y0: ArrayLike, x: ArrayLike, y: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """Gnomonic offsets (u, v) in degrees on the sky of (x, y) around (x0, y0).

    u runs along the X axis, v along the Y axis; u**2 + v**2 is the squared
    separation to within (separation**4), so a beam that is circular on the
    sky is circular in (u, v) even at large X, where a step in Y is worth only
    cos(X) degrees.  Used by fits of the beam and to lay out scan circles.  Centres and
    points broadcast (one centre per environment in a batch).
    """
    d0, e_u, e_v = _tangent_basis(x0, y0)
    d = xy_to_enu(x, y)
    w = np.sum(d * d0, axis=-1)
    return (_scalar(np.degrees(np.arctan2(np.sum(d * e_u, axis=-1), w))),
            _scalar(np.degrees(np.arctan2(np.sum(d * e_v, axis=-1), w))))


def from_local_offsets(x0: ArrayLike, y0: ArrayLike, u: ArrayLike, v: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """Inverse of :func:`local_offsets`."""
    d0, e_u, e_v = _tangent_basis(x0, y0)
    tu = np.tan(np.radians(np.asarray(u, dtype=float)))[..., None]
    tv = np.tan(np.radians(np.asarray(v, dtype=float)))[..., None]
    d = d0 + tu * e_u + tv * e_v
    x, y = enu_to_xy(d / np.linalg.norm(d, axis=-1, keepdims=True))
    return _scalar(x), _scalar(y)


def _scalar(a):
    a = np.asarray(a)
    return float(a) if a.ndim == 0 else a
