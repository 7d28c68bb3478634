"""A target lookup must not cost more the longer the session: the simulator asks where the target
is four times a dwell, and an 8-hour random walk's grid has 32,400 points (1 s apart)."""

import tracemalloc

import numpy as np

from shared.config import SiteConfig
from shared.physics.targets import make_track

WALK = {"kind": "random_walk", "x0_deg": 10.0, "y0_deg": 20.0, "sigma_v_deg_s": 0.01, "tau_s": 600.0,
        "max_speed_deg_s": 0.05, "seed": 1, "t0": 0.0}


def _peak_bytes_of_lookup(track, t: float) -> int:
    track.xy_at(t)  # warm: anything built once is not the lookup's cost
    tracemalloc.start()
    try:
        track.xy_at(t)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_random_walk_lookup_touches_o1_memory_however_long_the_walk():
    short = make_track(WALK | {"duration_s": 3600.0}, SiteConfig())
    long = make_track(WALK | {"duration_s": 48 * 3600.0}, SiteConfig())
    column_bytes = long._times.size * 8
    # A strided column handed to np.interp is copied whole (1.4 MB here) on every call.
    assert _peak_bytes_of_lookup(long, 1000.5) < column_bytes / 100
    assert _peak_bytes_of_lookup(long, 1000.5) <= _peak_bytes_of_lookup(short, 1000.5) + 1024


def test_lookups_equal_plain_interpolation_of_the_grid():
    track = make_track(WALK | {"duration_s": 3600.0}, SiteConfig())
    t = np.array([0.0, 0.25, 1799.5, 3600.0])
    enu = np.array(track._enu)  # the grid's values, in whatever memory order
    want = np.stack([np.interp(t, track._times, np.ascontiguousarray(enu[:, i])) for i in range(3)], axis=-1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    assert np.array_equal(track.enu(t), want)


def test_a_sky_grid_extended_by_later_times_stays_cheap_to_read():
    track = make_track({"kind": "catalog", "name": "M33"}, SiteConfig())
    t0 = 1755781200.0  # 2025-08-21 13:00 UTC
    track.xy_at(t0)
    first = track._times.size
    track.xy_at(t0 + 8 * 3600.0)  # past the first grid's 6 h margin: the grid is extended (concatenated)
    assert track._times.size > first
    assert _peak_bytes_of_lookup(track, t0 + 1000.0) < track._times.size * 8 / 4
