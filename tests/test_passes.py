"""Passes (shared/physics/passes.py, `beamlock passes`): found where they are, with what they ask of the
mount, and checked against an independent computation (sgp4 and astropy, written here)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from beamlock.cli import main
from shared.config import MountConfig, SiteConfig
from shared.paths import ROOT
from shared.physics import astro
from shared.physics.passes import find_passes
from shared.physics.targets import make_track

LEO_TLE = ROOT / "targets" / "synthetic-leo.tle"


def _sky(el_of_t, az_of_t):
    def azel(t):
        t = np.asarray(t, dtype=float)
        return az_of_t(t), el_of_t(t)
    return azel


def test_a_pass_of_a_known_path_is_found_to_the_tolerance():
    # El rises and sets as a sine, up from t = 100 s to 1100 s: above 10 deg from asin(1/6).
    el = lambda t: 60.0 * np.sin(np.pi * (t - 100.0) / 1000.0)
    az = lambda t: 90.0 + 0.0 * t
    found = find_passes(_sky(el, az), 0.0, 2000.0, min_el_deg=10.0, step_s=10.0, tol_s=0.01)
    assert len(found) == 1
    p = found[0]
    aos = 100.0 + 1000.0 * math.asin(10.0 / 60.0) / math.pi
    assert abs(p.aos_t - aos) < 0.02 and abs(p.los_t - (1100.0 - (aos - 100.0))) < 0.02
    assert abs(p.tca_t - 600.0) < 0.02 and abs(p.max_el_deg - 60.0) < 1e-6
    assert p.rises and p.sets and p.keyhole_s is None and p.wrap is None


def test_a_window_that_starts_or_ends_inside_a_pass_says_so():
    el = lambda t: 30.0 + 0.0 * t
    (p,) = find_passes(_sky(el, lambda t: 0.0 * t), 0.0, 500.0, min_el_deg=10.0)
    assert (p.rises, p.sets, p.aos_t, p.los_t) == (False, False, 0.0, 500.0)


def test_bad_windows_are_refused():
    azel = _sky(lambda t: 0.0 * t, lambda t: 0.0 * t)
    for t0, t1 in ((10.0, 10.0), (0.0, 15 * 86400.0), (0.0, math.nan), (math.inf, 1.0)):
        with pytest.raises(ValueError):
            find_passes(azel, t0, t1)
    with pytest.raises(ValueError):
        find_passes(azel, 0.0, 100.0, step_s=0.0)


def test_an_az_el_mount_sees_the_keyhole_gap_and_the_wrap_side():
    # Near the zenith: El up to 89.5 deg, and the azimuth swings 180 deg around the top (at most
    # 15 deg/s, faster than the axis's 6 deg/s for 12.4 s; El above the 1 deg keyhole's 89 for 10 s).
    el = lambda t: 89.5 - 0.1 * np.abs(t - 500.0)
    mount = MountConfig(geometry="azel", az_min_deg=0.0, az_max_deg=450.0, rate_az_deg_s=6.0, keyhole_deg=1.0)

    def swing(start, turn):
        return lambda t: start + turn / (1.0 + np.exp(-(t - 500.0) / 3.0))

    (p,) = find_passes(_sky(el, swing(350.0, 180.0)), 0.0, 1000.0, min_el_deg=10.0, step_s=5.0, mount=mount)
    assert p.max_az_rate_deg_s == pytest.approx(15.0, rel=0.02)
    assert 12.0 <= p.keyhole_s <= 15.0
    ((a, b),) = p.keyhole_spans  # one span, around the top
    assert a < 500.0 < b and b - a == pytest.approx(p.keyhole_s, abs=1.0)
    assert p.wrap == "unwrap"  # 350 -> 530 deg fits no side of a 0-450 deg wrap
    (p,) = find_passes(_sky(el, swing(10.0, -180.0)), 0.0, 1000.0, min_el_deg=10.0, step_s=5.0, mount=mount)
    assert p.wrap == "az+360"  # 10 -> -170 deg is 370 -> 190 on the wrap's second turn
    (p,) = find_passes(_sky(el, swing(100.0, 180.0)), 0.0, 1000.0, min_el_deg=10.0, step_s=5.0, mount=mount)
    assert p.wrap == "az" and p.out_of_reach_s == 0.0
    slow = MountConfig(geometry="azel", rate_az_deg_s=20.0, keyhole_deg=0.1)
    (p,) = find_passes(_sky(el, swing(100.0, 180.0)), 0.0, 1000.0, min_el_deg=10.0, step_s=5.0, mount=slow)
    assert p.keyhole_s == 0.0


def test_an_xy_mount_counts_the_time_beyond_its_soft_limits():
    # Low in the east, El 5 -> 30 -> 5 deg: X beyond +-60 deg while El is below ~30 deg there.
    el = lambda t: 30.0 - 25.0 * np.abs(t - 500.0) / 500.0
    mount = MountConfig(geometry="xy", x_min_deg=-60.0, x_max_deg=60.0)
    (p,) = find_passes(_sky(el, lambda t: 90.0 + 0.0 * t), 0.0, 1000.0, min_el_deg=5.0, mount=mount)
    assert p.out_of_reach_s > 900.0 and p.wrap is None
    low = lambda t: 30.0 - 28.0 * np.abs(t - 500.0) / 500.0  # down to 2 deg: X = 88 deg
    (p,) = find_passes(_sky(low, lambda t: 90.0 + 0.0 * t), 0.0, 1000.0, min_el_deg=1.0, mount=MountConfig())
    assert 0.0 < p.out_of_reach_s < 200.0  # the default +-85 deg: only below El 5 deg


# --- an independent computation: sgp4 to TEME, astropy to the Earth-fixed frame, and the site's
# local east-north-up written out here (the project goes through astropy's AltAz frame instead)

def _independent_azel(line1: str, line2: str, times, site: SiteConfig):
    import astropy.units as u
    from astropy.coordinates import ITRS, TEME, CartesianRepresentation, EarthLocation
    from astropy.time import Time
    from sgp4.api import Satrec

    t = Time(np.asarray(times, dtype=float), format="unix", scale="utc")
    err, r, _ = Satrec.twoline2rv(line1, line2).sgp4_array(t.jd1, t.jd2)
    assert not np.any(err)
    sat = TEME(CartesianRepresentation(r.T * u.km), obstime=t).transform_to(ITRS(obstime=t)).cartesian
    here = EarthLocation.from_geodetic(site.lon_deg * u.deg, site.lat_deg * u.deg, site.height_m * u.m)
    d = np.stack([(sat.x - here.x).to_value(u.km), (sat.y - here.y).to_value(u.km), (sat.z - here.z).to_value(u.km)])
    lat, lon = math.radians(site.lat_deg), math.radians(site.lon_deg)  # geodetic: the local vertical
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    north = np.array([-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)])
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    e, n, z = east @ d, north @ d, up @ d
    return np.degrees(np.arctan2(e, n)) % 360.0, np.degrees(np.arctan2(z, np.hypot(e, n)))


def _leo_lines():
    (s,) = astro.parse_tle_text(LEO_TLE.read_text(), str(LEO_TLE))
    return s.line1, s.line2


@pytest.mark.slow
def test_beamlock_passes_matches_an_independent_computation(capfd):
    line1, line2 = _leo_lines()
    site = SiteConfig()
    t0 = astro.tle_epoch_unix(line1)  # 2026-03-15 12:00 UTC; a day: two passes above 10 deg
    assert main(["passes", "--target", str(LEO_TLE), "--start", "2026-03-15T12:00:00+00:00", "--hours", "24",
                 "--json"]) == 0
    out = json.loads(capfd.readouterr().out)
    assert out["min_el_deg"] == 10.0 and out["start_t"] == t0
    # Independently: the elevation every 20 s finds the passes, then every 0.5 s around each one.
    coarse = np.arange(t0, t0 + 24 * 3600.0, 20.0)
    up = _independent_azel(line1, line2, coarse, site)[1] >= 10.0
    runs = np.flatnonzero(np.diff(up.astype(int)))
    rises, sets = coarse[runs[~up[runs]] + 1], coarse[runs[up[runs]]]
    assert not up[0] and not up[-1] and len(rises) == len(sets) >= 2
    assert len(out["passes"]) == len(rises)
    for p, a, b in zip(out["passes"], rises, sets):
        t = np.arange(a - 40.0, b + 40.0, 0.5)
        _, el = _independent_azel(line1, line2, t, site)
        above = t[el >= 10.0]
        k = int(np.argmax(el))
        assert abs(p["aos_t"] - above[0]) <= 5.0 and abs(p["los_t"] - above[-1]) <= 5.0
        assert abs(p["tca_t"] - t[k]) <= 5.0 and abs(p["max_el_deg"] - el[k]) <= 0.1
    assert max(p["max_el_deg"] for p in out["passes"]) > 75.0  # the high pass the scenarios fly


def test_a_fast_satellites_track_is_interpolated_finely_enough():
    # The ephemeris and the simulator interpolate a target's path on a grid: a 30 s grid puts an
    # ISS-class pass 1.2 deg off at culmination; the fast grid keeps it within 0.002 deg.
    line1, line2 = _leo_lines()
    site = SiteConfig()
    aos = astro.tle_epoch_unix(line1) + 17641.0
    t = np.arange(aos, aos + 400.0, 0.7)
    track = make_track({"kind": "tle", "name": "SYNTH LEO", "line1": line1, "line2": line2, "max_age_days": 1e4},
                       site)
    az, el = track.azel(t)
    ref_az, ref_el = _independent_azel(line1, line2, t, site)
    assert el.max() > 75.0
    sep = np.degrees(np.arccos(np.clip(
        np.sin(np.radians(el)) * np.sin(np.radians(ref_el))
        + np.cos(np.radians(el)) * np.cos(np.radians(ref_el)) * np.cos(np.radians(az - ref_az)), -1.0, 1.0)))
    assert sep.max() < 0.005, sep.max()  # the astropy AltAz path against the one written here, and the grid


def test_the_cli_says_what_is_wrong_with_its_input(tmp_path, capfd):
    two = tmp_path / "two.tle"
    line1, line2 = _leo_lines()
    two.write_text(f"A\n{line1}\n{line2}\nB\n{line1}\n{line2}\n")
    cases = [(["--target", "nope"], "unknown target 'nope'"),
             (["--target", str(tmp_path / "missing.tle")], "no such file"),
             (["--target", str(two)], "pick one with --name"),
             (["--target", str(two), "--name", "C"], "no set named 'C'"),
             (["--target", "moon", "--hours", "0"], "argument --hours: must be a number more than 0 and at most"),
             (["--target", "moon", "--hours", "nan"], "argument --hours: must be"),
             (["--target", "moon", "--min-el", "95"], "argument --min-el: must be a number -90 or more and at most 90"),
             (["--target", "moon", "--start", "yesterday"], "is not an ISO date-time"),
             (["--target", "moon", "--start", "2026-03-15T12:00:00"], "needs a UTC offset"),
             (["--target", "moon", "--site", "13.7"], "give LAT,LON")]
    for argv, said in cases:
        try:
            rc = main(["passes", *argv])
        except SystemExit as exc:  # a flag's range: argparse's own exit
            rc = exc.code
        assert rc == 2, argv
        assert said in capfd.readouterr().err, argv


def test_a_scenario_brings_its_window_site_and_mount_and_stale_elements_are_said(capfd):
    # A random walk is defined only in its scenario's window, which is the default one.
    assert main(["passes", "--target", str(ROOT / "scenarios" / "random-walk.toml"), "--json"]) == 0
    out = json.loads(capfd.readouterr().out)
    assert out["hours"] == pytest.approx(4.0) and out["geometry"] == "xy" and len(out["passes"]) == 1
    assert main(["passes", "--target", str(LEO_TLE), "--start", "2027-03-15T12:00:00+00:00", "--hours", "1"]) == 0
    assert "elements of 2026-03-15 12:00 UTC are 365.0 days old" in capfd.readouterr().err


def test_a_southern_or_western_site_is_a_value_not_an_option(capfd):
    assert main(["passes", "--target", str(LEO_TLE), "--site", "-33.92,-18.42,10", "--start",
                 "2026-03-15T12:00:00+00:00", "--hours", "24", "--json"]) == 0
    out = json.loads(capfd.readouterr().out)
    assert (out["site"]["lat_deg"], out["site"]["lon_deg"], out["site"]["height_m"]) == (-33.92, -18.42, 10.0)
    assert out["passes"]  # an ISS-class orbit passes over 34 S as well


def test_the_wrap_turns_that_hold_a_path_and_the_one_nearer_the_dish():
    from shared.physics.passes import turn_az, wrap_turns

    wrap = MountConfig(geometry="azel", az_min_deg=0.0, az_max_deg=450.0)
    through_north = np.array([60.0, 30.0, 0.0, 340.0, 300.0])  # decreasing through north
    assert wrap_turns(wrap, through_north) == [(1, False)]  # only 420 -> 300 holds it on 0-450
    assert turn_az(60.0, [(1, False)], near_az_deg=0.0) == 420.0
    wide = MountConfig(geometry="azel", az_min_deg=-180.0, az_max_deg=450.0)
    sides = wrap_turns(wide, np.array([30.0, 45.0, 60.0]))
    assert sides == [(0, False), (1, False)]  # 30 -> 60 and 390 -> 420
    assert turn_az(30.0, sides, near_az_deg=400.0) == 390.0 and turn_az(30.0, sides, near_az_deg=-100.0) == 30.0
    assert turn_az(30.0, sides) == 30.0  # with nothing to be near, the lower
    assert wrap_turns(wrap, np.linspace(0.0, 500.0, 101) % 360.0) == []  # 500 deg of azimuth: more than the wrap
    assert turn_az(30.0, []) is None


def test_a_rotator_with_180_deg_of_elevation_takes_a_pass_over_the_top_where_no_turn_holds_it():
    from shared.physics.passes import turn_az, wrap_turns

    # 322 -> 45 -> 129 deg through north, up to 60 deg: on a 0..450 wrap no turn holds it (from 322
    # it runs to 489); over the top it is 142 -> 225 -> 309 deg at elevations 180 - El.
    az = np.array([322.0, 350.0, 20.0, 45.0, 80.0, 129.0])
    el = np.array([12.0, 35.0, 55.0, 60.0, 40.0, 12.0])
    upright = MountConfig(geometry="azel", az_min_deg=0.0, az_max_deg=450.0)
    flipping = MountConfig(geometry="azel", az_min_deg=0.0, az_max_deg=450.0, el_max_deg=180.0)
    assert wrap_turns(upright, az, el) == []
    assert wrap_turns(flipping, az, el) == [(0, True)]
    assert turn_az(322.0, [(0, True)]) == pytest.approx(142.0)
    # Where an upright side holds a pass, it is taken, flipping or not.
    assert turn_az(30.0, wrap_turns(flipping, az[3:] * 0 + 30.0, el[3:])) == 30.0
    # A rotator that does not reach 180 - El of the pass's lowest point cannot flip it.
    short = MountConfig(geometry="azel", az_min_deg=0.0, az_max_deg=450.0, el_max_deg=150.0)
    assert wrap_turns(short, az, el) == []
