"""The LSRK velocity correction of a direction seen from a site, fast enough for every dwell.

A line at rest in the kinematic local standard of rest (LSRK: the Sun moving at
20 km/s towards RA 18h, Dec +30 of B1900, astropy's definition) is received
Doppler-shifted by the observer's own motion: the Earth's rotation (up to
0.46 km/s), its orbit (30 km/s) and the Sun's motion.  If u is the observer's
velocity relative to the LSRK, the correction towards a unit direction n is

    corr = u . n         v_lsrk = v_topo + corr

(astropy's SkyCoord.radial_velocity_correction gives the barycentric part of u,
SpectralCoord.with_observer_stationary_relative_to("lsrk") the whole; they agree
with this to ~0.01 km/s, tests/test_hi_line.py checks it).  u and the rotation
from the site's east-north-up axes to ICRS are computed with astropy on a 60 s
grid of times, an hour at a time, and interpolated: a dwell costs a few
microseconds, not the ~50 ms of an astropy call.  Over 60 s the Earth turns
0.25 deg, so the interpolation is good to 0.1 m/s and a fraction of an arc-second.

Used by the simulator (where to put a source's line) and the SDR service (the
LSRK axis of a spectrum): the same code on both sides.  No I/O; astropy is
imported when a frame is first used (shared/physics/astro.py keeps it offline).
"""

from __future__ import annotations

import math

import numpy as np

from shared.physics.astro import configure_offline

GRID_S = 60.0
CHUNK_S = 3600.0
_KEEP_CHUNKS = 8


class LsrkFrame:
    """The observer's LSRK velocity and orientation at one site, over time."""

    def __init__(self, lat_deg: float, lon_deg: float, height_m: float):
        self.site = (float(lat_deg), float(lon_deg), float(height_m))
        self._chunks: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def of(cls, site) -> "LsrkFrame":
        """The frame of a SiteConfig."""
        return cls(site.lat_deg, site.lon_deg, site.height_m)

    # --- the two things a dwell needs --------------------------------------------------
    def correction_kms(self, t: float, enu) -> float:
        """LSRK minus topocentric radial velocity (km/s) towards a direction (east, north, up) at unix t."""
        rot, u = self._at(t)
        return float(u @ (rot @ _unit(enu)))

    def radec_deg(self, t: float, enu) -> tuple[float, float]:
        """ICRS RA/Dec (deg) of a direction (east, north, up) at unix t; within an arc-minute
        (annual aberration is folded into the rotation)."""
        rot, _ = self._at(t)
        x, y, z = rot @ _unit(enu)
        return math.degrees(math.atan2(y, x)) % 360.0, math.degrees(math.asin(max(-1.0, min(1.0, z))))

    # --- the grid ------------------------------------------------------------------------
    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not math.isfinite(t):
            raise ValueError(f"LSRK correction at a time that is not finite: {t!r}")
        start = math.floor(t / CHUNK_S) * CHUNK_S
        if start not in self._chunks:
            if len(self._chunks) >= _KEEP_CHUNKS:
                self._chunks.pop(next(iter(self._chunks)))
            self._chunks[start] = self._compute(start + np.arange(0.0, CHUNK_S + GRID_S, GRID_S))
        rots, us = self._chunks[start]
        f = (t - start) / GRID_S
        i = min(int(f), len(us) - 2)
        w = f - i
        return (1 - w) * rots[i] + w * rots[i + 1], (1 - w) * us[i] + w * us[i + 1]

    def _compute(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """At each time: the rotation (3x3) taking east-north-up vectors to ICRS, and u (km/s, ICRS axes)."""
        import astropy.units as u
        from astropy.coordinates import AltAz, EarthLocation, SkyCoord, get_body_barycentric_posvel
        from astropy.coordinates.builtin_frames.lsr import V_OFFSET_LSRK
        from astropy.time import Time

        configure_offline()
        lat, lon, h = self.site
        loc = EarthLocation.from_geodetic(lon=lon * u.deg, lat=lat * u.deg, height=h * u.m)
        tt = Time(times, format="unix", scale="utc")
        # The site's east, north and up axes as sky directions at each time (no refraction).
        frame = AltAz(obstime=tt[:, None], location=loc, pressure=0 * u.hPa)
        axes = SkyCoord(az=[[90.0, 0.0, 0.0]] * u.deg, alt=[[0.0, 0.0, 90.0]] * u.deg, frame=frame)
        cols = axes.icrs.cartesian.xyz.value  # (3 components, times, 3 axes)
        rots = np.transpose(cols, (1, 0, 2))  # (times, component, axis): columns are e, n, up
        # The observer's velocity: the Earth's about the barycentre, the site's about the geocentre,
        # the barycentre's about the LSRK.
        _, v_earth = get_body_barycentric_posvel("earth", tt)
        _, v_site = loc.get_gcrs_posvel(tt)
        v = (v_earth.xyz + v_site.xyz).to_value(u.km / u.s).T + V_OFFSET_LSRK.d_xyz.to_value(u.km / u.s)
        return rots, v


def _unit(enu) -> np.ndarray:
    v = np.asarray(enu, dtype=float).reshape(3)
    n = float(np.linalg.norm(v))
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"not a direction: {enu!r}")
    return v / n
