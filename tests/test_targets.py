"""Unit tests of shared.physics.targets: target specs, the seeded random walk, fixed and catalogue targets."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from shared.physics import coords
from shared.config import SiteConfig
from shared.physics.targets import TargetSpecError, make_track, random_walk_xy

KMITL = SiteConfig()
T0 = dt.datetime(2025, 8, 21, 13, 0, tzinfo=dt.timezone.utc).timestamp()


def walk_spec(**changes) -> dict:
    spec = {"kind": "random_walk", "x0_deg": 10.0, "y0_deg": 20.0, "sigma_v_deg_s": 0.01, "tau_s": 600.0,
            "max_speed_deg_s": 0.05, "seed": 1, "t0": T0, "duration_s": 600.0}
    spec.update(changes)
    return spec


# =============================================================== random walk: determinism

def test_random_walk_is_deterministic_for_a_seed():
    t1, x1, y1 = random_walk_xy(walk_spec(seed=42))
    t2, x2, y2 = random_walk_xy(walk_spec(seed=42))
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(y1, y2)


def test_random_walk_differs_for_another_seed():
    _, x1, y1 = random_walk_xy(walk_spec(seed=42))
    _, x2, y2 = random_walk_xy(walk_spec(seed=43))
    assert x1[0] == x2[0] == 10.0 and y1[0] == y2[0] == 20.0  # both start at x0, y0
    assert np.max(np.abs(x1 - x2)) > 0.1
    assert np.max(np.abs(y1 - y2)) > 0.1


def test_random_walk_tracks_agree_between_holders_of_the_spec():
    spec = walk_spec(seed=5)
    a, b = make_track(dict(spec), KMITL), make_track(dict(spec), KMITL)
    times = T0 + np.array([0.0, 0.5, 17.25, 300.0, 599.0])
    xa, ya = a.xy(times)
    xb, yb = b.xy(times)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(ya, yb)
    assert a.xy_at(T0) == pytest.approx((10.0, 20.0), abs=1e-9)


def test_random_walk_grid_covers_the_duration_and_an_hour_more():
    t, x, y = random_walk_xy(walk_spec(duration_s=600.0))
    assert t[0] == T0
    np.testing.assert_allclose(np.diff(t), 1.0)
    assert t[-1] >= T0 + 600.0 + 3600.0 - 1
    assert x.shape == y.shape == t.shape


def test_random_walk_outside_its_span_is_an_error():
    track = make_track(walk_spec(duration_s=600.0), KMITL)
    with pytest.raises(TargetSpecError, match="outside"):
        track.xy_at(T0 - 10.0)
    with pytest.raises(TargetSpecError, match="outside"):
        track.xy_at(T0 + 10 * 3600.0)


# =============================================================== random walk: statistics

SIGMA, TAU, VMAX = 0.01, 600.0, 0.05


@pytest.fixture(scope="module")
def long_walk():
    """200000 s (333 correlation times) of the scenario's walk."""
    t, x, y = random_walk_xy(walk_spec(x0_deg=0.0, y0_deg=0.0, sigma_v_deg_s=SIGMA, tau_s=TAU,
                                       max_speed_deg_s=VMAX, seed=2025, duration_s=200_000.0))
    return t, x, y


def test_stationary_per_axis_speed_sd_is_sigma_v(long_walk):
    _, x, y = long_walk
    for pos in (x, y):
        v = np.diff(pos)  # deg per 1 s step
        assert v.std() == pytest.approx(SIGMA, rel=0.20)
        assert abs(v.mean()) < 0.2 * SIGMA


def test_velocity_decorrelates_on_tau(long_walk):
    _, x, y = long_walk
    lag = int(0.1 * TAU)
    for pos in (x, y):
        v = np.diff(pos)
        v = v - v.mean()
        r = float(np.mean(v[:-lag] * v[lag:]) / v.var())
        assert r == pytest.approx(math.exp(-0.1), abs=0.03)


def test_speed_never_exceeds_max_speed(long_walk):
    _, x, y = long_walk
    for pos in (x, y):
        assert np.max(np.abs(np.diff(pos))) <= VMAX + 1e-12


def test_speed_clip_binds_when_sigma_is_large():
    _, x, _ = random_walk_xy(walk_spec(sigma_v_deg_s=0.05, max_speed_deg_s=0.02, duration_s=2000.0))
    v = np.abs(np.diff(x))
    assert v.max() == pytest.approx(0.02, rel=1e-9)
    assert np.mean(v >= 0.02 - 1e-12) > 0.05  # the clip is really exercised


def test_walk_stays_within_roughly_the_default_bound(long_walk):
    _, x, y = long_walk
    # bound_deg defaults to 60; beyond it the velocity relaxes homewards over ~tau, so an
    # excursion overshoots by at most about max_speed * tau / 2 (15 deg here).
    for pos in (x, y):
        assert np.max(np.abs(pos)) < 60.0 + 15.0


def test_walk_is_brought_back_to_a_small_bound():
    bound = 5.0
    _, x, y = random_walk_xy(walk_spec(x0_deg=0.0, y0_deg=0.0, bound_deg=bound, max_speed_deg_s=0.02,
                                       tau_s=60.0, duration_s=20_000.0, seed=3))
    for pos in (x, y):
        assert np.max(np.abs(pos)) < bound + 2.0
        assert np.mean(np.abs(pos) <= bound) > 0.8
    assert np.max(np.abs(np.concatenate([x, y]))) > bound  # it does reach the bound (the test is live)


# =============================================================== fixed targets

def test_fixed_azel_target_stays_put():
    track = make_track({"kind": "fixed", "az_deg": 125.0, "el_deg": 63.0}, KMITL)
    times = np.array([0.0, T0, T0 + 86400.0])
    az, el = track.azel(times)
    np.testing.assert_allclose(az, 125.0)
    np.testing.assert_allclose(el, 63.0)
    x, y = track.xy(times)
    ex, ey = coords.azel_to_xy(125.0, 63.0)
    np.testing.assert_allclose(x, ex)
    np.testing.assert_allclose(y, ey)
    assert track.kind == "fixed" and track.name == "fixed"


def test_fixed_xy_target_stays_put():
    track = make_track({"kind": "fixed", "x_deg": 21.86, "y_deg": -16.28, "name": "Thaicom-4"}, KMITL)
    assert track.xy_at(T0) == pytest.approx((21.86, -16.28), abs=1e-12)
    assert track.xy_at(T0 + 1e6) == pytest.approx((21.86, -16.28), abs=1e-12)
    az, el = track.azel([T0])
    assert az[0] == pytest.approx(125.0, abs=0.1) and el[0] == pytest.approx(63.0, abs=0.1)
    assert track.name == "Thaicom-4"


def test_scalar_time_gives_one_sample():
    track = make_track({"kind": "fixed", "x_deg": 1.0, "y_deg": 2.0}, KMITL)
    x, y = track.xy(T0)
    assert x.shape == (1,) and y.shape == (1,)


# =============================================================== catalogue

@pytest.fixture(scope="module")
def m33():
    return make_track({"kind": "catalog", "name": "M33"}, KMITL)


def test_m33_at_kmitl_at_midnight_local(m33):
    # The paper notes: El 34.5 deg at 24:00 UTC+7 on 2025-08-21.
    t = dt.datetime(2025, 8, 21, 17, 0, tzinfo=dt.timezone.utc).timestamp()
    az, el = m33.azel([t])
    assert el[0] == pytest.approx(34.5, abs=0.5)
    assert 0.0 < az[0] < 180.0  # rising in the east
    assert m33.name == "M33" and m33.ra_dec is not None


def test_m33_rises_during_the_papers_window(m33):
    # Below the horizon at 20:00 UTC+7, up (and rising) by 22:00 UTC+7: it rises near 21:18.
    _, el = m33.azel(T0 + np.array([0.0, 3600.0, 7200.0, 4 * 3600.0]))
    assert el[0] < 0 < el[2]
    assert np.all(np.diff(el) > 0)


def test_m33_interpolation_is_smooth(m33):
    # Between the 30 s grid points the interpolated position moves at the sidereal rate, no jumps.
    t = T0 + 3 * 3600.0 + np.arange(0.0, 120.0, 1.0)
    x, y = m33.xy(t)
    steps = coords.separation_deg(x[:-1], y[:-1], x[1:], y[1:])
    assert np.all(steps < 0.0045)  # 15 arcsec/s is 0.0042 deg/s at most
    assert np.all(steps > 0.0)


# =============================================================== the Sun, the Moon, planets

def test_the_moon_interpolated_on_the_grid_matches_astropy_directly():
    """The Moon moves fastest of the bodies (sidereal plus ~0.5 deg/h, and its parallax changes with
    the hour angle): the 30 s grid still gives its position to well under a millidegree."""
    from shared.physics import astro

    moon = make_track({"kind": "body", "name": "Moon"}, KMITL)
    assert moon.name == "Moon" and moon.kind == "body"
    t = T0 + 3600.0 + np.array([0.0, 7.3, 15.0, 22.9, 1000.1, 3599.5])
    az, el = moon.azel(t)
    az_d, el_d = astro.body_to_azel("moon", t, KMITL.lat_deg, KMITL.lon_deg, KMITL.height_m)
    sep = coords.separation_deg(*coords.azel_to_xy(az, el), *coords.azel_to_xy(az_d, el_d))
    assert np.all(sep < 1e-4), sep


def test_a_body_is_computed_for_the_tracks_site():
    sun_here = make_track({"kind": "body", "name": "sun"}, KMITL)
    sun_there = make_track({"kind": "body", "name": "sun"}, SiteConfig(lat_deg=-33.9, lon_deg=18.4))
    _, el_here = sun_here.azel([T0])
    _, el_there = sun_there.azel([T0])
    assert abs(el_here[0] - el_there[0]) > 10


# =============================================================== spec errors

@pytest.mark.parametrize("spec, words", [
    ({"kind": "comet"}, ("unknown target kind", "comet")),
    ({"name": "M33"}, ("unknown target kind",)),
    ({"kind": "fixed", "az_deg": 1.0, "el_deg": 40.0, "colour": "red"}, ("unknown key", "colour")),
    ({"kind": "random_walk", **{k: v for k, v in walk_spec().items() if k != "kind"}, "speed": 1},
     ("unknown key", "speed")),
    ({"kind": "fixed", "az_deg": 10.0}, ("missing", "el_deg")),
    ({"kind": "fixed"}, ("missing",)),
    ({"kind": "radec", "ra_deg": 10.0}, ("missing", "dec_deg")),
    ({k: v for k, v in walk_spec().items() if k != "tau_s"}, ("missing", "tau_s")),
    ({k: v for k, v in walk_spec().items() if k != "t0"}, ("missing", "t0")),
    ({"kind": "fixed", "az_deg": math.nan, "el_deg": 40.0}, ("az_deg", "finite")),
    ({"kind": "fixed", "x_deg": 1.0, "y_deg": math.inf}, ("y_deg", "finite")),
    (walk_spec(sigma_v_deg_s=math.nan), ("sigma_v_deg_s", "finite")),
    ({"kind": "fixed", "az_deg": True, "el_deg": 40.0}, ("az_deg",)),
    ({"kind": "fixed", "az_deg": "125", "el_deg": 40.0}, ("az_deg",)),
    ({"kind": "fixed", "az_deg": 125.0, "el_deg": 95.0}, ("el_deg", "out of range")),
    (walk_spec(tau_s=0.0), ("tau_s", "out of range")),
    (walk_spec(seed=-1), ("seed", "out of range")),
    ({"kind": "catalog", "name": "M34"}, ("M34",)),
    ({"kind": "tle", "name": "X", "line1": 1, "line2": 2}, ("line1",)),
    ({"kind": "tle", "name": "X", "line1": "1 28786U", "line2": "2 28786"}, ("malformed TLE line 1",)),
    ({"kind": "tle", "file": "geo.tle", "name": "X"}, ("'file'", "loaded")),
    ({"kind": "body", "name": "pluto"}, ("unknown body 'pluto'", "known: sun, moon")),
    ({"kind": "body"}, ("unknown body",)),
    ({"kind": "body", "name": "sun", "ra_deg": 1.0}, ("unknown key", "ra_deg")),
])
def test_bad_specs_raise_target_spec_error_naming_the_problem(spec, words):
    with pytest.raises(TargetSpecError) as info:
        make_track(spec, KMITL)
    for w in words:
        assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"


@pytest.mark.parametrize("spec", [None, [1, 2], "M33", 5])
def test_a_spec_that_is_not_a_map(spec):
    with pytest.raises(TargetSpecError, match="map"):
        make_track(spec, KMITL)


def test_target_spec_error_is_a_value_error():
    assert issubclass(TargetSpecError, ValueError)
