"""The frame a policy tracks in: the sky (the paper's), or offsets on the ephemeris (program track).

In the sky frame the policy sees where the dish pointed and says where to point: X/Y.  In the
ephemeris frame ([agent] program_track = true) the session drives the dish along the target's
ephemeris and the policy steers an offset on top of it, as an antenna control unit adds offsets
to its program track: each dwell reaches the policy as its gnomonic offset (u, v) from the
ephemeris at the dwell's mid-time, and the policy's aims and scan points are offsets added to
the ephemeris at the time their dwell is expected.  A target crossing the sky at a degree a second
then looks still to the tracker: what is left is the pointing-model error, the dish's flexure, a
stale element set's drift.  The largest step per axis ([agent] max_step_deg) then limits how
fast the offset changes, not how fast the dish moves, and the mount's limits apply to the sum.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from shared.physics import coords

ExpectedSky = Callable[[float], tuple[float, float]]  # the ephemeris' X/Y at a time


class SkyFrame:
    """The policy's coordinates are the sky's X/Y (the paper's protocol)."""

    program_track = False

    def to_policy(self, x_deg: float, y_deg: float, t: float) -> tuple[float, float]:
        return x_deg, y_deg

    def to_sky(self, x_deg: float, y_deg: float, t: float) -> tuple[float, float]:
        return x_deg, y_deg


class EphemerisFrame:
    """The policy's coordinates are gnomonic offsets (u along X, v along Y, deg) from the ephemeris."""

    program_track = True

    def __init__(self, ephemeris_xy: ExpectedSky, cache_size: int = 64):
        self._ephemeris_xy = ephemeris_xy
        self._cache: dict[float, tuple[float, float]] = {}
        self._cache_size = cache_size

    def ephemeris_xy(self, t: float) -> tuple[float, float]:
        """The ephemeris at t, asked once for each time (a step asks of each dwell twice)."""
        xy = self._cache.get(t)
        if xy is None:
            xy = self._ephemeris_xy(t)
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[t] = xy
        return xy

    def to_policy(self, x_deg: float, y_deg: float, t: float) -> tuple[float, float]:
        ex, ey = self.ephemeris_xy(t)
        u, v = coords.local_offsets(ex, ey, x_deg, y_deg)
        return float(u), float(v)

    def to_sky(self, u_deg: float, v_deg: float, t: float) -> tuple[float, float]:
        ex, ey = self.ephemeris_xy(t)
        x, y = coords.from_local_offsets(ex, ey, u_deg, v_deg)
        return float(np.asarray(x)), float(np.asarray(y))


