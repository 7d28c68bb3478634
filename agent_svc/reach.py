"""When a target out of the mount's reach comes back into it, and so where the dish waits for it.

A goto refused as out of reach (below the mask, beyond a soft limit, in the zenith keyhole) puts a
program-tracked session in WAIT.  Rather than hold wherever the dish was, it waits at the nearest
legal point of the target's coming path: where the path (the ephemeris plus the offset the policy
has) is first back in reach, so that the first step after the wait is a step's move, not a slew.
The search samples the path every COARSE_S up to REACH_HORIZON_S ahead and refines the first
reachable sample by halving to FINE_S.  Reach is judged as the mount judges it: its geometry's
limits (shared/physics/mount_geometry.py) and the site's elevation limit, with the scan circle's
margin that the session asks before it tracks.
"""

from __future__ import annotations

from typing import Callable

from shared.physics import coords
from shared.physics.mount_geometry import Geometry, OutOfReach

REACH_HORIZON_S = 1800.0  # a target out of reach for longer is waited for step by step
COARSE_S = 10.0           # the path's samples ahead
FINE_S = 0.5              # the first reachable time, to this

SkyPath = Callable[[float], tuple[float, float]]  # t -> X/Y (deg)


def in_reach(geometry: Geometry, min_el_deg: float, x_deg: float, y_deg: float) -> bool:
    try:
        geometry.to_axes(x_deg, y_deg)
    except OutOfReach:
        return False
    return float(coords.elevation_of_xy(x_deg, y_deg)) >= min_el_deg


def next_in_reach(path: SkyPath, t0: float, t_end: float, geometry: Geometry, min_el_deg: float) -> float | None:
    """The first time after t0 (to FINE_S, before t_end and within REACH_HORIZON_S) at which
    path(t) is in reach; None where it is not in that time."""
    t_last = min(t_end, t0 + REACH_HORIZON_S)
    before, t = t0, t0 + COARSE_S
    while t <= t_last:
        if in_reach(geometry, min_el_deg, *path(t)):
            while t - before > FINE_S:  # the path is out of reach at `before` and in reach at t
                mid = 0.5 * (before + t)
                before, t = (before, mid) if in_reach(geometry, min_el_deg, *path(mid)) else (mid, t)
            return t
        before, t = t, t + COARSE_S
    return None
