"""The hydrogen line's mode: M33's profile, the LSRK correction against astropy's own, the
simulated line in the receiver's band and its SNR, the FITS spectra's LSRK axis on two dates
months apart, and a session that tracks M33 on the line's SNR (in-memory bus, real services)."""

from __future__ import annotations

import datetime as dt
import statistics
import time
import warnings

import numpy as np
import pytest

from beamlock.client import run_track
from conftest import scenario_file
from sdr_svc.line_mode import LineMode
from sdr_svc.spectrum import average_spectrum
from shared.physics import coords, hi_line
from shared.physics.astro import lookup_source
from shared.physics.hi_line import C_KMS, M33
from shared.physics.lsrk import LsrkFrame
from shared.protocol.messages import DwellRequest
from shared.scenario import load_scenario
from sim_svc.world import World

AUGUST = "2025-08-21T23:00:00+07:00"   # M33 from KMITL: the line received ~25 km/s up
JANUARY = "2026-01-20T19:00:00+07:00"  # five months on, the Earth's orbit takes it ~25 km/s down


def hi_world(tmp_path, start, minutes=30, **receiver):
    t0 = dt.datetime.fromisoformat(start)
    end = (t0 + dt.timedelta(minutes=minutes)).isoformat()
    sc = load_scenario(scenario_file(tmp_path, base="m33-hi.toml", scenario={"start": start, "end": end},
                                     receiver=receiver))
    return sc, World(sc, speed=0.0)


def point_at_target(world, offset_x_deg=0.0):
    for _ in range(3):
        x, y = world.target.xy_at(world.t + 2.0)
        world.goto(x + offset_x_deg, y, 1.0, 1.0)
    return x + offset_x_deg, y


def aim(x, y, i, label="aim"):
    return DwellRequest(duration_s=1.0, label=label, dwell_id=i, commanded_x_deg=x, commanded_y_deg=y,
                        measured_x_deg=x, measured_y_deg=y)


def w50_centre(velocity, line):
    """Midpoint of the profile's 50 % points, interpolated between channels (a horn is the peak,
    so the systemic velocity is the middle of the edges, as HI work measures it)."""
    order = np.argsort(velocity)
    v, y = velocity[order], line[order]
    half = 0.5 * np.mean(np.sort(y)[-5:])
    above = np.nonzero(y >= half)[0]
    lo, hi = above[0], above[-1]
    v_lo = np.interp(half, [y[lo - 1], y[lo]], [v[lo - 1], v[lo]])
    v_hi = np.interp(half, [y[hi + 1], y[hi]], [v[hi + 1], v[hi]])
    return 0.5 * (v_lo + v_hi)


def test_m33_profile_is_double_horned_with_the_published_width():
    lo, hi = M33.width_at(0.5)
    assert 195 < hi - lo < 205                                 # W50 ~ 200 km/s
    assert 0.5 * (lo + hi) == pytest.approx(M33.systemic_kms, abs=0.01)
    assert -181 < M33.systemic_kms < -178                      # -179 km/s heliocentric, -0.7 to LSRK radio
    assert M33.brightness(M33.systemic_kms) < 0.75             # a trough between the horns
    assert M33.brightness([lo - 40, hi + 40]).max() < 0.01
    assert M33.brightness(np.linspace(-400, 100, 5001)).max() == pytest.approx(1.0, abs=1e-4)


def test_the_configuration_names_what_shared_hi_line_holds():
    # shared/config.py spells these out so that importing it stays free of numpy.
    from shared.config import ReceiverConfig, SimConfig
    from shared.fields import limits

    assert ReceiverConfig().rest_frequency_hz == hi_line.HI_REST_HZ
    assert set(limits(SimConfig, "hi_profile")["choices"]) == set(hi_line.PROFILES)


def test_doppler_helpers_invert_each_other():
    f = np.array([1420.0e6, 1421.3e6])
    assert np.allclose(hi_line.lsrk_hz(hi_line.topocentric_hz(f, 27.5), 27.5), f, rtol=1e-15)
    assert np.allclose(hi_line.radio_frequency_hz(hi_line.radio_velocity_kms(f)), f, rtol=1e-15)
    # A line at rest in the LSRK, seen by an observer approaching it at 30 km/s, is received higher.
    assert hi_line.radio_velocity_kms(hi_line.topocentric_hz(hi_line.HI_REST_HZ, 30.0)) == pytest.approx(-30.0, abs=0.01)


def test_lsrk_correction_agrees_with_astropy_spectralcoord():
    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation, SkyCoord, SpectralCoord
    from astropy.time import Time

    lat, lon, h = 13.730872, 100.787426, 5.0
    frame = LsrkFrame(lat, lon, h)
    loc = EarthLocation.from_geodetic(lon=lon * u.deg, lat=lat * u.deg, height=h * u.m)
    for iso, az, el in (("2025-08-21T16:17:31", 61.0, 23.0), ("2026-01-20T12:40:07", 300.0, 72.0)):
        t = Time(iso, scale="utc")
        enu = coords.azel_to_enu(az, el)
        sky = SkyCoord(az=az * u.deg, alt=el * u.deg,
                       frame=AltAz(obstime=t, location=loc, pressure=0 * u.hPa)).icrs
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            topo = SpectralCoord(hi_line.HI_REST_HZ * u.Hz, observer=loc.get_itrs(obstime=t),
                                 target=SkyCoord(ra=sky.ra, dec=sky.dec, distance=1e6 * u.kpc))
            ratio = float((topo.with_observer_stationary_relative_to("lsrk") / topo).decompose())
        assert frame.correction_kms(t.unix, enu) == pytest.approx((1 / ratio - 1) * C_KMS, abs=0.02)
        ra, dec = frame.radec_deg(t.unix, enu)
        assert sky.separation(SkyCoord(ra=ra * u.deg, dec=dec * u.deg)).arcmin < 1.0


def test_the_line_snr_follows_the_beam_and_vanishes_off_source(tmp_path):
    sc, world = hi_world(tmp_path, AUGUST)
    mode = LineMode(sc.config)
    seen = {}
    for offset in (0.0, 1.0, 6.0):  # on axis, at half power (the beam is 2 deg wide), off the source
        x, y = point_at_target(world, offset)
        snrs, gains = [], []
        for i in range(12):
            snrs.append(mode(world.iq(1.0), aim(x, y, i), i).snr_linear)
            gains.append(world.truth(world.t).gain)
        seen[offset] = statistics.mean(snrs), statistics.mean(gains)
    (on, g_on), (half, g_half), (off, g_off) = seen[0.0], seen[1.0], seen[6.0]
    assert on > 300 and g_on > 0.98 and 0.4 < g_half < 0.6 and g_off < 1e-6  # ~27.5 dB on axis
    assert half / g_half == pytest.approx(on / g_on, rel=0.06)                # proportional to the gain
    assert off < 3                                                             # radiometer noise alone, sd 1


def test_fits_spectra_carry_the_lsrk_axis_on_two_dates_months_apart(tmp_path):
    from astropy.io import fits

    m33 = lookup_source("M33")
    seen = {}
    for start in (AUGUST, JANUARY):
        out = tmp_path / start[:7]
        sc, world = hi_world(tmp_path, start, spectra_dir=str(out))
        mode = LineMode(sc.config)
        x, y = point_at_target(world)
        for i in range(1, 17):
            mode(world.iq(1.0), aim(x, y, i), i)
        files = sorted(out.iterdir())
        assert len(files) == 16 and all(f.suffix == ".fits" and not f.name.startswith(".") for f in files)
        line = 0.0
        for f in files:
            with fits.open(f) as hdul:
                h = hdul[0].header
                line = line + hdul["LINE"].data.astype(float)
                assert hdul[0].data.shape == (256,)
        assert (h["CTYPE1"], h["CUNIT1"], h["SPECSYS"], h["SSYSOBS"]) == ("FREQ", "Hz", "LSRK", "TOPOCENT")
        assert h["RESTFRQ"] == pytest.approx(1420.405751768e6)
        assert (h["DWELLID"], h["LABEL"]) == (16, "aim")
        assert (h["MOUNTX"], h["MOUNTY"]) == pytest.approx((x, y)) and (h["CMDX"], h["CMDY"]) == pytest.approx((x, y))
        az, el = coords.xy_to_azel(x, y)
        assert (h["AZ"], h["EL"]) == pytest.approx((az, el), abs=1e-6)
        assert abs(h["RA"] - m33.ra_deg) < 0.2 and abs(h["DEC"] - m33.dec_deg) < 0.2
        assert abs(dt.datetime.fromisoformat(h["DATE-OBS"] + "+00:00").timestamp() - world.t) < 30
        freq = h["CRVAL1"] + (np.arange(h["NAXIS1"]) + 1 - h["CRPIX1"]) * h["CDELT1"]
        seen[start] = (w50_centre(C_KMS * (1 - freq / h["RESTFRQ"]), line), h["VELOSYS"] / 1000.0)
    (v_aug, obs_aug), (v_jan, obs_jan) = seen[AUGUST], seen[JANUARY]
    # The Earth's motion moved the received line by tens of km/s between the dates ...
    assert abs(obs_aug - obs_jan) > 30
    # ... and the LSRK axis puts it back where the profile is, on both.
    assert v_aug == pytest.approx(M33.systemic_kms, abs=3.0)
    assert v_jan == pytest.approx(M33.systemic_kms, abs=3.0)


def test_a_dwell_without_pointing_keeps_the_topocentric_axis(tmp_path):
    from astropy.io import fits

    sc, world = hi_world(tmp_path, AUGUST, spectra_dir=str(tmp_path / "spectra"))
    point_at_target(world)
    spec = LineMode(sc.config)(world.iq(1.0), DwellRequest(duration_s=1.0, label="park"), 7)
    assert spec.correction_kms is None and spec.pointing is None
    with fits.open(next((tmp_path / "spectra").iterdir())) as hdul:
        h = hdul[0].header
        assert h["SPECSYS"] == "TOPOCENT" and h["VELOSYS"] == 0.0 and "RA" not in h and h["LABEL"] == "park"


def test_bad_spectra_directory_and_a_window_off_the_band_are_one_line_errors(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    sc, world = hi_world(tmp_path, AUGUST, spectra_dir=str(blocker / "spectra"))
    with pytest.raises(ValueError, match=r"^\[receiver\] spectra_dir .*cannot create it"):
        LineMode(sc.config)
    sc, world = hi_world(tmp_path, AUGUST, line_center_kms=2000.0)
    x, y = point_at_target(world)
    with pytest.raises(ValueError, match="outside the band .*tune \\[receiver\\] lo_hz"):
        LineMode(sc.config)(world.iq(1.0), aim(x, y, 1), 1)
    with pytest.raises(ValueError, match="shorter than one spectrum"):
        average_spectrum(np.zeros(100, np.complex64), 256)


def test_hi_keys_leave_carrier_mode_alone(tmp_path):
    base = load_scenario(scenario_file(tmp_path, scenario={"start": AUGUST, "end": JANUARY}))
    hi_keys = load_scenario(scenario_file(tmp_path, scenario={"start": AUGUST, "end": JANUARY},
                                          receiver={"channels": 64, "line_center_kms": 0.0},
                                          sim={"hi_line_to_noise": 99.0}))
    a, b = World(base, speed=0.0), World(hi_keys, speed=0.0)
    for w in (a, b):
        point_at_target(w)
    assert np.array_equal(a.iq(1.0).iq, b.iq(1.0).iq)


def test_a_simulated_hi_dwell_costs_a_few_milliseconds(tmp_path):
    sc, world = hi_world(tmp_path, AUGUST)
    point_at_target(world)
    world.iq(1.0)  # the first computes the hour's LSRK grid with astropy
    costs = []
    for _ in range(30):
        t0 = time.perf_counter()
        world.iq(1.0)
        costs.append(time.perf_counter() - t0)
    assert statistics.median(costs) < 0.01  # ~1 ms for 16384 samples; an astropy call a dwell would be ~50


@pytest.mark.slow
def test_a_session_on_the_line_tracks_m33(memory, tmp_path):
    """The whole stack in memory, the SDR service in the line's mode (the scenario as its config)."""
    spectra = tmp_path / "spectra"
    path = scenario_file(tmp_path, base="m33-hi.toml",
                         scenario={"start": AUGUST, "end": "2025-08-21T23:30:00+07:00"},
                         receiver={"spectra_dir": str(spectra)})
    memory.service("sim", "--speed", "0")
    memory.service("sdr", "--config", str(path))
    for name in ("mount", "ephemeris", "agent"):
        memory.service(name)
    s = run_track(memory.transport(), load_scenario(path), "fit", 1, show_status=False)
    assert s["phase"] == "DONE", s.get("message")
    assert s["steps"] > 80 and s["mae_deg"] < 0.06 and s["max_deg"] < 0.2
    assert s["mean_snr_db"] > 24  # the line's SNR, ~27.5 dB on axis
    files = list(spectra.glob("*.fits"))
    assert len(files) >= 4 * s["steps"]  # every scan and aim dwell
