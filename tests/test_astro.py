"""Tests of shared.physics.astro: offline catalogue, RA/Dec and TLE to Az/El, rise time."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from astropy.time import Time

# The repository has no conftest/pyproject putting its root on sys.path yet.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.physics import astro  # noqa: E402
from shared.physics.coords import azel_to_xy  # noqa: E402

KMITL = (13.730872, 100.787426, 0.0)  # lat, lon (deg), height (m)
M33_RISE = Time("2025-08-21T14:18:00", scale="utc").unix


@pytest.fixture(autouse=True)
def no_network(monkeypatch):
    """Any attempt to reach the internet fails the test."""
    def refuse(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args}")
    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def m33():
    return astro.lookup_source("M33")


# -------------------------------------------------------------- catalogue

def test_catalogue_contents():
    for name in ("M33", "Cas A", "Cyg A", "Tau A", "Vir A", "Sgr A*", "Orion A"):
        assert name in astro.CATALOGUE
    s = m33()
    assert s.ra_deg == pytest.approx(15 * (1 + 33 / 60 + 50.02 / 3600))
    assert s.dec_deg == pytest.approx(30 + 39 / 60 + 36.7 / 3600)
    assert astro.CATALOGUE["Sgr A*"].dec_deg == pytest.approx(-(29 + 28.2 / 3600))
    assert astro.CATALOGUE["Orion A"].dec_deg == pytest.approx(-(5 + 23 / 60 + 28 / 3600))


@pytest.mark.parametrize("name, canonical", [
    ("m 33", "M33"), ("Triangulum", "M33"), ("  M33 ", "M33"),
    ("crab", "Tau A"), ("TAU A", "Tau A"), ("3C 461", "Cas A"), ("3c461", "Cas A"),
    ("M87", "Vir A"), ("cygnus a", "Cyg A"), ("sgra*", "Sgr A*"), ("m42", "Orion A"),
])
def test_lookup_aliases(name, canonical):
    assert astro.lookup_source(name).name == canonical


def test_lookup_unknown():
    with pytest.raises(astro.UnknownSourceError) as exc:
        astro.lookup_source("Andromeda")
    assert isinstance(exc.value, ValueError)
    msg = str(exc.value)
    assert "Andromeda" in msg
    for name in astro.CATALOGUE:
        assert name in msg


# ------------------------------------------------------------ RA/Dec -> Az/El

def test_m33_at_midnight_local():
    t = Time("2025-08-21T17:00:00", scale="utc").unix  # 24:00 UTC+7
    az, el = astro.radec_to_azel(m33().ra_deg, m33().dec_deg, t, *KMITL)
    assert az.shape == el.shape == (1,)
    assert el[0] == pytest.approx(34.5, abs=0.5)


def test_m33_rises_near_1418_utc():
    ts = M33_RISE + np.array([-180.0, 180.0])
    _, el = astro.radec_to_azel(m33().ra_deg, m33().dec_deg, ts, *KMITL)
    assert el[0] < 0 < el[1]


def test_radec_vectorised_fast_and_shaped():
    ts = M33_RISE + 60.0 * np.arange(1000)
    astro.radec_to_azel(0.0, 0.0, ts[:2], *KMITL)  # warm up (IERS tables load)
    t0 = time.perf_counter()
    az, el = astro.radec_to_azel(m33().ra_deg, m33().dec_deg, ts, *KMITL)
    assert time.perf_counter() - t0 < 1.0
    assert az.shape == el.shape == (1000,)
    # The vectorised result agrees with a scalar call.
    az5, el5 = astro.radec_to_azel(m33().ra_deg, m33().dec_deg, ts[500], *KMITL)
    assert (az5[0], el5[0]) == pytest.approx((az[500], el[500]), abs=1e-9)


# ------------------------------------------------------------------ rise time

def test_rise_time_m33():
    t0 = Time("2025-08-21T13:00:00", scale="utc").unix
    t1 = Time("2025-08-21T17:00:00", scale="utc").unix
    s = m33()
    tr = astro.rise_time(s.ra_deg, s.dec_deg, t0, t1, 0.0, *KMITL)
    assert tr is not None
    assert abs(tr - M33_RISE) < 180.0
    # Refined to ~1 s: just below the limit 2 s earlier, at/above it at tr.
    _, el = astro.radec_to_azel(s.ra_deg, s.dec_deg, [tr - 2.0, tr], *KMITL)
    assert el[0] < 0.0 <= el[1]
    # Already up at the start of the window -> t_start.
    assert astro.rise_time(s.ra_deg, s.dec_deg, t1, t1 + 3600, 0.0, *KMITL) == t1


def test_rise_time_never():
    s = m33()
    # M33 is below the horizon at KMITL from about 04:10 to 14:18 UTC.
    t0 = Time("2025-08-21T05:00:00", scale="utc").unix
    t1 = Time("2025-08-21T13:00:00", scale="utc").unix
    assert astro.rise_time(s.ra_deg, s.dec_deg, t0, t1, 0.0, *KMITL) is None
    # Dec -80 never gets above about -3.7 deg at latitude 13.7 N.
    assert astro.rise_time(0.0, -80.0, t0, t0 + 86400, 0.0, *KMITL,
                           step_s=600.0) is None


# -------------------------------------------------------------------- TLE

def _checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (c == "-") for c in line[:68]) % 10


def _with_checksum(body: str) -> str:
    assert len(body) == 68
    return body + str(_checksum(body))


def geo_tle(lon_deg: float, epoch: Time) -> tuple[str, str]:
    """Synthetic circular equatorial geostationary TLE above lon_deg at epoch."""
    year = epoch.datetime.year
    day = (epoch - Time(f"{year}-01-01T00:00:00", scale="utc")).jd + 1.0
    # With i = 0 and e = 0, RAAN + argp + M is the satellite's angle from the
    # TEME x axis; TEME -> Earth-fixed is a rotation by GMST (IAU 1982).
    gmst = epoch.sidereal_time("mean", "greenwich", model="IAU1982").deg
    angle = (gmst + lon_deg) % 360.0
    l1 = _with_checksum(
        f"1 28786U 06020A   {year % 100:02d}{day:012.8f}  .00000000  00000-0  00000-0 0  999")
    l2 = _with_checksum(
        f"2 28786 {0.0:8.4f} {0.0:8.4f} 0000000 {0.0:8.4f} {angle:8.4f} {1.00273791:11.8f}    1")
    return l1, l2


GEO_EPOCH = Time("2025-09-02T12:00:00", scale="utc")  # 2025 day 245.5


def test_geo_tle_is_well_formed():
    l1, l2 = geo_tle(119.5, GEO_EPOCH)
    assert len(l1) == len(l2) == 69
    assert l1[18:32] == "25245.50000000"
    assert l1[68] == str(_checksum(l1)) and l2[68] == str(_checksum(l2))


def test_geostationary_pointing():
    # The core check: the paper's Thaicom-4 pointing in mount coordinates.
    x, y = azel_to_xy(125.0, 63.0)
    assert (x, y) == pytest.approx((21.86, -16.28), abs=0.05)

    l1, l2 = geo_tle(119.5, GEO_EPOCH)
    az, el = astro.tle_to_azel(l1, l2, GEO_EPOCH.unix, *KMITL)
    assert az[0] == pytest.approx(125.0, abs=0.5)
    assert el[0] == pytest.approx(63.0, abs=0.5)
    x, y = azel_to_xy(az[0], el[0])
    assert (x, y) == pytest.approx((21.86, -16.28), abs=0.05)

    # Geostationary: essentially still over six hours (vectorised call).
    az, el = astro.tle_to_azel(l1, l2, GEO_EPOCH.unix + 3600 * np.arange(7), *KMITL)
    assert az.shape == (7,)
    assert np.ptp(az) < 0.5 and np.ptp(el) < 0.5


def test_tle_errors():
    l1, l2 = geo_tle(119.5, GEO_EPOCH)
    with pytest.raises(ValueError, match="malformed TLE line 1"):
        astro.tle_to_azel(l1[:40], l2, GEO_EPOCH.unix, *KMITL)
    bad = l2[:68] + str((int(l2[68]) + 1) % 10)
    with pytest.raises(ValueError, match="checksum"):
        astro.tle_to_azel(l1, bad, GEO_EPOCH.unix, *KMITL)
    with pytest.raises(ValueError, match="malformed TLE line 2"):
        astro.tle_to_azel(l1, l1, GEO_EPOCH.unix, *KMITL)
    # Mean motion 20 rev/day puts the orbit inside the Earth -> sgp4 error 6.
    low = _with_checksum(l2[:52] + f"{20.0:11.8f}" + l2[63:68])
    with pytest.raises(ValueError, match="sgp4 error"):
        astro.tle_to_azel(l1, low, GEO_EPOCH.unix, *KMITL)


# -------------------------------------------------------------------- the Sun, the Moon, planets

def _sun_elevation_low_precision(unix_t: float, lat_deg: float, lon_deg: float) -> float:
    """The Astronomical Almanac's low-precision Sun (about 0.01 deg) and the hour angle from GMST:
    an independent check of astropy's built-in ephemeris and of the AltAz frame."""
    n = unix_t / 86400.0 + 2440587.5 - 2451545.0
    mean_lon = np.radians(280.460 + 0.9856474 * n)
    g = np.radians(357.528 + 0.9856003 * n)
    ecl_lon = mean_lon + np.radians(1.915) * np.sin(g) + np.radians(0.020) * np.sin(2 * g)
    eps = np.radians(23.439 - 4e-7 * n)
    ra = np.arctan2(np.cos(eps) * np.sin(ecl_lon), np.cos(ecl_lon))
    dec = np.arcsin(np.sin(eps) * np.sin(ecl_lon))
    gmst = np.radians(280.46061837 + 360.98564736629 * n)
    ha = gmst + np.radians(lon_deg) - ra
    lat = np.radians(lat_deg)
    return float(np.degrees(np.arcsin(np.sin(lat) * np.sin(dec) + np.cos(lat) * np.cos(dec) * np.cos(ha))))


def test_sun_elevation_matches_a_simple_formula_through_the_day():
    t0 = Time("2025-09-02T00:00:00", scale="utc").unix
    times = t0 + 3600.0 * np.arange(0, 24, 1.5)
    az, el = astro.body_to_azel("sun", times, *KMITL)
    expected = [_sun_elevation_low_precision(t, KMITL[0], KMITL[1]) for t in times]
    np.testing.assert_allclose(el, expected, atol=0.05)
    # Local noon at KMITL (100.79 E) is near 05:17 UTC; there the Sun culminates at 90 - |lat - dec|,
    # due south of the zenith in early September (dec +7.9 < lat 13.7).
    noon = t0 + 3600.0 * np.linspace(4.5, 6.0, 91)
    az, el = astro.body_to_azel("sun", noon, *KMITL)
    i = int(np.argmax(el))
    assert 5.0 < (noon[i] - t0) / 3600.0 < 5.5
    assert el[i] == pytest.approx(90.0 - (KMITL[0] - 7.9), abs=0.3)
    assert az[i] == pytest.approx(180.0, abs=3.0)


def test_the_moon_is_topocentric():
    """The Moon seen from the site sits lower than its geocentric direction by its parallax,
    asin(R / d) cos(El) (about 0.95 deg x cos El): the site's position is in the computation."""
    import astropy.units as u
    from astropy.coordinates import get_body

    t = Time("2025-09-02T13:30:00", scale="utc")
    az, el = astro.body_to_azel("moon", t.unix, *KMITL)
    geo = get_body("moon", t, ephemeris="builtin")
    direction_only = geo.realize_frame(geo.represent_as("unitspherical"))  # infinitely far: no parallax
    aa = direction_only.transform_to(astro._altaz(t, astro._location(*KMITL)))
    parallax = np.degrees(np.arcsin(6378.0 / geo.distance.to(u.km).value))
    assert 0.8 < parallax < 1.05
    assert float(aa.alt.deg) - el[0] == pytest.approx(parallax * np.cos(np.radians(el[0])), abs=0.03)
    # And from the other side of the Earth the Moon is elsewhere in the sky.
    _, el_far = astro.body_to_azel("moon", t.unix, -KMITL[0], KMITL[1] - 180.0, 0.0)
    assert abs(el_far[0] - el[0]) > 10


def test_bodies_need_no_download(monkeypatch):
    import astropy.utils.data as data

    def refuse(*args, **kwargs):
        raise AssertionError(f"download attempted: {args}")
    monkeypatch.setattr(data, "download_file", refuse)
    t = Time("2025-09-02T13:30:00", scale="utc").unix + 3600.0 * np.arange(4)
    for name in astro.BODIES:
        az, el = astro.body_to_azel(name, t, *KMITL)
        assert az.shape == el.shape == (4,) and np.all(np.isfinite(el))


def test_unknown_body_lists_the_known_ones():
    assert astro.lookup_body(" Jupiter ") == "jupiter"
    with pytest.raises(astro.UnknownSourceError, match="unknown body 'pluto'; known: sun, moon, mercury"):
        astro.lookup_body("pluto")
