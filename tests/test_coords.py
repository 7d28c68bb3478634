"""Unit tests of shared.physics.coords: the X-over-Y mount convention and angles on the sky."""

from __future__ import annotations

import numpy as np
import pytest

from shared.physics import coords


def wrap180(a):
    """Angle difference folded into [-180, 180)."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


@pytest.fixture
def rng():
    return np.random.default_rng(20250821)


# --------------------------------------------------------------- the paper's fixed points

def test_thaicom4_from_kmitl_reproduces_the_papers_measured_pointing():
    # Thaicom-4 seen from KMITL: Az 125.0, El 63.0; the paper measured x = 21.86, y = -16.28.
    x, y = coords.azel_to_xy(125.0, 63.0)
    assert x == pytest.approx(21.86, abs=0.05)
    assert y == pytest.approx(-16.28, abs=0.05)


def test_thaicom4_labels_are_not_swapped():
    # The paper's Eq. 1-2 swap X and Y; the convention here must not.
    x, y = coords.azel_to_xy(125.0, 63.0)
    assert x > 0 > y


def test_zenith_is_origin_both_ways():
    for az in (0.0, 77.0, 180.0, 300.0):
        x, y = coords.azel_to_xy(az, 90.0)
        assert x == pytest.approx(0.0, abs=1e-9)
        assert y == pytest.approx(0.0, abs=1e-9)
    _, el = coords.xy_to_azel(0.0, 0.0)
    assert el == pytest.approx(90.0, abs=1e-12)
    assert coords.elevation_of_xy(0.0, 0.0) == pytest.approx(90.0, abs=1e-12)


def test_cardinal_directions():
    # East on the horizon is X = +90; north at El 45 is Y = +45; south at El 45 is Y = -45.
    x, _ = coords.azel_to_xy(90.0, 0.0)
    assert x == pytest.approx(90.0, abs=1e-9)
    x, y = coords.azel_to_xy(0.0, 45.0)
    assert (x, y) == pytest.approx((0.0, 45.0), abs=1e-9)
    x, y = coords.azel_to_xy(180.0, 45.0)
    assert (x, y) == pytest.approx((0.0, -45.0), abs=1e-9)


# --------------------------------------------------------------- round trips

def test_azel_xy_azel_round_trip_over_random_sky(rng):
    az = rng.uniform(0.0, 360.0, 2000)
    el = rng.uniform(1.0, 89.0, 2000)
    x, y = coords.azel_to_xy(az, el)
    az2, el2 = coords.xy_to_azel(x, y)
    assert np.max(np.abs(wrap180(az2 - az))) < 1e-9
    assert np.max(np.abs(el2 - el)) < 1e-9


def test_xy_azel_xy_round_trip_over_random_mount_positions(rng):
    x = rng.uniform(-85.0, 85.0, 5000)
    y = rng.uniform(-85.0, 85.0, 5000)
    above = coords.elevation_of_xy(x, y) > 1.0
    x, y = x[above], y[above]
    assert x.size > 1000  # the grid really covers the sky above 1 deg
    az, el = coords.xy_to_azel(x, y)
    x2, y2 = coords.azel_to_xy(az, el)
    assert np.max(np.abs(x2 - x)) < 1e-9
    assert np.max(np.abs(y2 - y)) < 1e-9


def test_elevation_of_xy_matches_xy_to_azel(rng):
    x = rng.uniform(-89.0, 89.0, 3000)
    y = rng.uniform(-89.0, 89.0, 3000)
    _, el = coords.xy_to_azel(x, y)
    np.testing.assert_allclose(coords.elevation_of_xy(x, y), el, atol=1e-9)


# --------------------------------------------------------------- separation

@pytest.mark.parametrize("y", [-70.0, -20.0, 0.0, 35.0, 80.0])
def test_separation_along_x_is_the_x_distance(y):
    # A step in X at fixed Y runs along a great circle, at any Y.
    for x1, x2 in ((0.0, 1.0), (-30.0, 12.5), (50.0, 80.0), (10.0, 10.25)):
        assert coords.separation_deg(x1, y, x2, y) == pytest.approx(abs(x2 - x1), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("x", [0.0, 30.0, 60.0, 75.0])
def test_small_y_step_is_worth_cos_x_on_the_sky(x):
    dy = 1e-3
    sep = coords.separation_deg(x, 20.0, x, 20.0 + dy)
    assert sep == pytest.approx(np.cos(np.radians(x)) * dy, rel=1e-6)


def test_separation_is_symmetric(rng):
    x1, y1, x2, y2 = rng.uniform(-80.0, 80.0, (4, 500))
    np.testing.assert_allclose(coords.separation_deg(x1, y1, x2, y2),
                               coords.separation_deg(x2, y2, x1, y1), rtol=1e-12, atol=1e-12)


def test_separation_of_tiny_angles_is_accurate():
    # acos(a . b) would lose these to rounding; 1e-6 deg must still come out as 1e-6 deg.
    assert coords.separation_deg(20.0, -30.0, 20.0 + 1e-6, -30.0) == pytest.approx(1e-6, rel=1e-6)
    assert coords.separation_deg(0.0, 0.0, 0.0, 1e-6) == pytest.approx(1e-6, rel=1e-6)
    assert coords.separation_deg(60.0, 10.0, 60.0, 10.0 + 1e-6) == pytest.approx(0.5e-6, rel=1e-6)
    assert coords.separation_deg(45.0, 45.0, 45.0, 45.0) == 0.0


def test_separation_is_the_angle_between_the_unit_vectors(rng):
    """The component-wise formula against the vectors' own cross and dot products."""
    x1, y1, x2, y2 = rng.uniform(-80.0, 80.0, (4, 500))
    a, b = coords.xy_to_enu(x1, y1), coords.xy_to_enu(x2, y2)
    by_vectors = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))
    np.testing.assert_allclose(coords.separation_deg(x1, y1, x2, y2), by_vectors, rtol=1e-12, atol=1e-12)


def test_hadec_to_xy_is_the_enu_vector_in_mount_axes(rng):
    ha, dec = rng.uniform(-180.0, 180.0, 500), rng.uniform(-89.0, 89.0, 500)
    for lat in (13.73, -33.9, 60.0):
        x, y = coords.hadec_to_xy(ha, dec, lat)
        ex, ey = coords.enu_to_xy(coords.hadec_to_enu(ha, dec, lat))
        np.testing.assert_array_equal(x, ex)
        np.testing.assert_array_equal(y, ey)


def test_separation_of_orthogonal_directions_is_90():
    assert coords.separation_deg(0.0, 0.0, 90.0, 0.0) == pytest.approx(90.0)
    assert coords.separation_deg(0.0, -45.0, 0.0, 45.0) == pytest.approx(90.0)


# --------------------------------------------------------------- local (gnomonic) offsets

def test_local_offsets_axes():
    x0, y0 = 60.0, 15.0
    u, v = coords.local_offsets(x0, y0, x0 + 0.5, y0)
    assert (u, v) == pytest.approx((0.5, 0.0), abs=1e-9)
    u, v = coords.local_offsets(x0, y0, x0, y0 + 1e-3)
    assert u == pytest.approx(0.0, abs=1e-8)  # second order in the step only
    assert v == pytest.approx(np.cos(np.radians(x0)) * 1e-3, rel=1e-6)
    assert coords.local_offsets(x0, y0, x0, y0) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_local_offsets_round_trip(rng):
    x0, y0 = 60.0, -25.0
    u = rng.uniform(-1.0, 1.0, 1000)
    v = rng.uniform(-1.0, 1.0, 1000)
    x, y = coords.from_local_offsets(x0, y0, u, v)
    u2, v2 = coords.local_offsets(x0, y0, x, y)
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)
    # and the other way round, from mount positions
    xs = x0 + rng.uniform(-1.0, 1.0, 500)
    ys = y0 + rng.uniform(-1.5, 1.5, 500)
    uu, vv = coords.local_offsets(x0, y0, xs, ys)
    x3, y3 = coords.from_local_offsets(x0, y0, uu, vv)
    np.testing.assert_allclose(x3, xs, atol=1e-9)
    np.testing.assert_allclose(y3, ys, atol=1e-9)


def test_local_offsets_are_circular_on_the_sky_at_x60(rng):
    # u^2 + v^2 is the squared separation for offsets up to 1 deg, even where a
    # step in Y is worth only cos(60) = 0.5 deg.
    x0, y0 = 60.0, 10.0
    u = rng.uniform(-1.0, 1.0, 2000)
    v = rng.uniform(-1.0, 1.0, 2000)
    keep = np.hypot(u, v) <= 1.0
    x, y = coords.from_local_offsets(x0, y0, u[keep], v[keep])
    sep = coords.separation_deg(x0, y0, x, y)
    rel = np.abs((u[keep] ** 2 + v[keep] ** 2) - sep ** 2) / sep ** 2
    assert np.max(rel) < 1e-3
    # the naive X/Y distance is not circular there: this is what the test guards against
    naive = np.hypot(x - x0, y - y0)
    assert np.max(np.abs(naive ** 2 - sep ** 2) / sep ** 2) > 0.5


# --------------------------------------------------------------- scalar and array inputs

def test_scalar_inputs_give_floats():
    x, y = coords.azel_to_xy(125.0, 63.0)
    az, el = coords.xy_to_azel(10.0, 20.0)
    for value in (x, y, az, el, coords.elevation_of_xy(1.0, 2.0), coords.separation_deg(0, 0, 1, 1)):
        assert isinstance(value, float)


def test_array_inputs_give_arrays_of_the_same_shape(rng):
    shape = (3, 4)
    az = rng.uniform(0, 360, shape)
    el = rng.uniform(5, 85, shape)
    x, y = coords.azel_to_xy(az, el)
    az2, el2 = coords.xy_to_azel(x, y)
    u, v = coords.local_offsets(10.0, 20.0, x, y)
    xb, yb = coords.from_local_offsets(10.0, 20.0, np.zeros(shape), np.zeros(shape))
    outs = (x, y, az2, el2, coords.elevation_of_xy(x, y), coords.separation_deg(x, y, 0.0, 0.0), u, v, xb, yb)
    for out in outs:
        assert isinstance(out, np.ndarray)
        assert out.shape == shape
    assert coords.azel_to_enu(az, el).shape == shape + (3,)
    # elementwise, arrays agree with scalars
    xs, ys = coords.azel_to_xy(float(az[1, 2]), float(el[1, 2]))
    assert (x[1, 2], y[1, 2]) == pytest.approx((xs, ys), abs=1e-12)
