"""A session through Hamlib's real rotctld: the loop closes through a rotator.

The mount drives Hamlib's dummy rotator (model 1) through the rotctld driver as an Az/El
mount; the simulator is only the sky and the receiver (`dish = "telemetry"`): it takes the
dish's direction from the mount's telemetry, so the SNR the tracker peaks on follows where the
rotator really is, on the wall clock.  A pointing-model error puts the beam 0.4 deg off what the
encoders say: only a tracker that peaks on the signal removes it.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os

import numpy as np
import pytest

from conftest import SITE, Bench, scenario_file
from test_e2e import beamlock

pytestmark = [pytest.mark.e2e, pytest.mark.hamlib]


def _live_scenario(tmp_path, rotctld_port: int, seconds: float):
    now = dt.datetime.now(dt.timezone.utc)
    return scenario_file(
        tmp_path,
        scenario={"name": "rotator-live", "start": (now - dt.timedelta(seconds=5)).isoformat(),
                  "end": (now + dt.timedelta(seconds=seconds)).isoformat(), "score_from": "rise"},
        # A fixed direction (a GEO satellite, say), 25 deg up and near north, where the dummy rotator
        # starts (0, 0): the first slew takes 4 s at its 6 deg/s.
        target={"kind": "fixed", "az_deg": 20.0, "el_deg": 25.0, "name": "fixed"},
        mount={"driver": "rotctld", "geometry": "azel", "az_min_deg": 0.0, "az_max_deg": 450.0,
               "rotctld": {"port": rotctld_port, "poll_s": 0.05, "tolerance_deg": 0.02}},
        # Short dwells and moves: the dummy turns 6 deg/s and every second here is a real one.
        sim={"dish": "telemetry", "timing": "servo", "measuring_period_s": 0.4, "dwells_per_step": 4,
             "pointing_model_x_deg": 0.4, "pointing_model_y_deg": 0.0},
        agent={"park_dwell_s": 1.0, "acquire_steps": 3},
    )


def _track(endpoint, path, policy):
    out = beamlock("track", "--connect", endpoint, "--scenario", str(path), "--policy", policy, "--json", "-q",
                   env=dict(os.environ, BEAMLOCK_SITE=SITE), timeout=150)
    result = json.loads(out.stdout)
    assert result["phase"] == "DONE", result
    from agent_svc.recorder import read_session

    return result, read_session(result["record"])[1]


def _rotator_position(port: int) -> tuple[float, float]:
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        s.sendall(b"+p\n")
        reply = s.recv(200).decode()
    return float(reply.split("Azimuth:")[1].split()[0]), float(reply.split("Elevation:")[1].split()[0])


def test_a_session_closes_the_loop_through_the_real_rotctld(tmp_path, rotctld):
    bench = Bench(tmp_path)
    try:
        endpoint = bench.router()
        first = _live_scenario(tmp_path, rotctld.port, seconds=20)
        bench.service("sim", "--scenario", str(first))
        for name in ("mount", "sdr", "ephemeris", "agent"):
            bench.service(name, "--config", str(first))
        # Open loop: the rotator goes where the ephemeris says, and the beam is off by the pointing
        # model's 0.4 deg of azimuth, 0.4 cos(25 deg) = 0.36 deg on the sky: the sim's beam is the
        # rotator's telemetry, not a model of its own.
        program, steps = _track(endpoint, first, "program")
        assert program["steps"] >= 5, program
        assert [s["error_deg"] for s in steps[1:]] == pytest.approx([0.4 * math.cos(math.radians(25.0))] * (len(steps) - 1), abs=0.03)
        az, el = _rotator_position(rotctld.port)
        assert az == pytest.approx(20.0, abs=0.1) and el == pytest.approx(25.0, abs=0.1)
        # Closed loop: the fit tracker peaks on the SNR and moves the rotator to where the beam is on.
        fit, steps = _track(endpoint, _live_scenario(tmp_path, rotctld.port, seconds=30), "fit")
        assert fit["steps"] >= 5, fit
        late = [s["error_deg"] for s in steps[-3:]]
        assert max(late) < 0.06, late
        assert fit["mean_snr_db"] > program["mean_snr_db"] + 0.2
        az, el = _rotator_position(rotctld.port)
        assert az == pytest.approx(20.0 - 0.4, abs=0.1), (az, el)  # the beam, not the encoders, is on it
    finally:
        bench.close()


def test_a_mount_started_before_its_rotctld_waits_for_it_and_survives_its_death(tmp_path):
    from conftest import Rotctld, wait_until
    from services.launcher import free_port

    port = free_port()
    path = _live_scenario(tmp_path, port, seconds=60)
    bench = Bench(tmp_path)
    try:
        bench.router()
        mount = bench.service("mount", "--config", str(path))
        client = bench.client()

        def mount_state():
            from beamlock.client import service_states

            return next((st.state for st in service_states(client, SITE) if st.service == "mount"), None)

        st = wait_until(lambda: mount_state(), 10, "the mount's state")
        assert st["state"] == "FAULT"
        assert st["reason"].startswith(f"driver not answering: rotctld at 127.0.0.1:{port}: cannot connect"), st
        rot = Rotctld(tmp_path, port)  # rotctld comes up: the mount connects by itself
        wait_until(lambda: mount_state()["state"] == "IDLE", 10, "the mount to connect")
        assert mount_state()["reason"] == "driver connected"
        rot.kill()  # and dies: the mount stays up, and says so on its next move
        assert mount.popen.poll() is None
    finally:
        bench.close()


# ----------------------------------------------------------------------------- a LEO pass, live

def _tle_moved_to(line1: str, line2: str, dt_s: float) -> tuple[str, str]:
    """The same orbit dt_s later, seen from the same ground: the epoch moves by dt_s and the node by
    the Earth's turn over dt_s (TEME goes to the Earth's frame by GMST alone), so every pass over a
    site comes dt_s later along the same az/el path."""
    import datetime as dt

    from astropy.time import Time

    from shared.physics import astro

    def gmst(unix):
        return Time(unix, format="unix", scale="utc").sidereal_time("mean", "greenwich", model="IAU1982").deg

    def checksum(body):
        return body + str(sum(int(c) if c.isdigit() else (c == "-") for c in body) % 10)

    old = astro.tle_epoch_unix(line1)
    new = dt.datetime.fromtimestamp(old + dt_s, dt.timezone.utc)
    day = (new - dt.datetime(new.year, 1, 1, tzinfo=dt.timezone.utc)).total_seconds() / 86400.0 + 1.0
    epoch = f"{new.year % 100:02d}{day:012.8f}"
    raan = (float(line2[17:25]) + gmst(old + dt_s) - gmst(old)) % 360.0
    return checksum(line1[:18] + epoch + line1[32:68]), checksum(line2[:17] + f"{raan:8.4f}" + line2[25:68])


def _sky_separation_deg(az1, el1, az2, el2):
    a1, e1, a2, e2 = (np.radians(v) for v in (az1, el1, az2, el2))
    cos = np.sin(e1) * np.sin(e2) + np.cos(e1) * np.cos(e2) * np.cos(a1 - a2)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_the_real_rotctld_follows_three_minutes_of_a_leo_pass_on_program_track(tmp_path):
    # The ISS-class pass of leo-azel.toml, moved to now: three minutes about its culmination at 77
    # deg, where the azimuth turns at up to 4.6 deg/s (the dummy turns 6).  The agent follows it on
    # program track with the sky from the rotator's telemetry, scanning at radius 0 so that the
    # commanded path is the ephemeris itself; the test reads the rotator on its own connection
    # five times a second and holds it to the path computed here with sgp4 and astropy.
    import subprocess
    import sys
    import threading
    import time

    from conftest import Rotctld
    from shared.config import SiteConfig
    from shared.paths import ROOT
    from shared.physics import astro
    from shared.physics.passes import find_passes
    from shared.physics.targets import make_track
    from test_passes import _independent_azel

    (sat,) = astro.parse_tle_text((ROOT / "targets" / "synthetic-leo.tle").read_text(), "synthetic-leo.tle")
    site = SiteConfig()
    old_start = astro.tle_epoch_unix(sat.line1) + 17400.0  # the high pass is about 4.9 h after the epoch
    track = make_track({"kind": "tle", "name": "SYNTH LEO", "line1": sat.line1, "line2": sat.line2,
                        "max_age_days": 1e4}, site)
    (p,) = [p for p in find_passes(track.azel, old_start, old_start + 900.0, site.elevation_limit_deg) if p.max_el_deg > 75]
    # The dummy starts at (0, 0), 53 s at 6 deg/s from where the three minutes begin (318 deg of
    # azimuth on the mount's 0-450 deg wrap).  Hamlib's azimuth offset (rotctld -o, a rotator's
    # calibration: it reports its own azimuth less the offset) starts it at 318 instead, and the
    # pass (320 -> 147 deg) stays within the dummy's own -180..450 deg.
    rotctld = Rotctld(tmp_path, None, "-o", "-318")
    t_from = time.time() + 18.0
    t_to = t_from + 180.0
    line1, line2 = _tle_moved_to(sat.line1, sat.line2, t_from + 90.0 - p.tca_t)
    tle = tmp_path / "leo-now.tle"
    tle.write_text(f"# SYNTHETIC: targets/synthetic-leo.tle moved to now\nSYNTH LEO\n{line1}\n{line2}\n")
    assert _independent_azel(line1, line2, [t_from + 90.0], site)[1][0] > 75.0  # the culmination, mid-way

    now = dt.datetime.now(dt.timezone.utc)
    path = scenario_file(
        tmp_path,
        scenario={"name": "rotator-leo", "start": (now - dt.timedelta(seconds=5)).isoformat(),
                  "end": dt.datetime.fromtimestamp(t_to, dt.timezone.utc).isoformat(), "score_from": "rise"},
        target={"kind": "tle", "file": str(tle), "name": "SYNTH LEO"},
        mount={"driver": "rotctld", "geometry": "azel", "az_min_deg": 0.0, "az_max_deg": 450.0,
               "rate_az_deg_s": 6.0, "rate_el_deg_s": 6.0,
               "rotctld": {"port": rotctld.port, "poll_s": 0.05, "tolerance_deg": 0.05}},
        sim={"dish": "telemetry", "timing": "servo", "measuring_period_s": 0.4, "dwells_per_step": 4,
             "pointing_model_x_deg": 0.0, "pointing_model_y_deg": 0.0},
        agent={"program_track": True, "knowledge": "ephemeris", "scan_radius_deg": 0.0, "acquire_steps": 1},
    )
    readings: list[tuple[float, float, float]] = []
    done = threading.Event()

    def read_the_rotator():
        import socket

        with socket.create_connection(("127.0.0.1", rotctld.port), timeout=2) as s:
            while not done.wait(0.2):
                t0 = time.time()
                s.sendall(b"+p\n")
                reply = b""
                while b"RPRT" not in reply:
                    reply += s.recv(200)
                text = reply.decode()
                readings.append((0.5 * (t0 + time.time()), float(text.split("Azimuth:")[1].split()[0]),
                                 float(text.split("Elevation:")[1].split()[0])))

    reader = threading.Thread(target=read_the_rotator, daemon=True)
    reader.start()
    bench = Bench(tmp_path)
    try:
        endpoint = bench.router()
        bench.service("sim", "--scenario", str(path))
        for name in ("mount", "sdr", "ephemeris", "agent"):
            bench.service(name, "--config", str(path))
        out = subprocess.run([sys.executable, "-m", "beamlock", "track", "--connect", endpoint, "--scenario", str(path),
                              "--policy", "program", "--json", "-q"], cwd=ROOT, capture_output=True, text=True,
                             timeout=t_to - time.time() + 60.0, env=dict(os.environ, BEAMLOCK_SITE=SITE))
    finally:
        done.set()
        reader.join(5)
        bench.close()
        rotctld.proc.stop()
    (tmp_path / "readings.json").write_text(json.dumps({"t_from": t_from, "readings": readings, "line1": line1, "line2": line2}))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["phase"] == "DONE", result
    t, az, el = np.array([r for r in readings if t_from <= r[0] <= t_to - 2.0]).T
    assert len(t) > 600  # five readings a second for three minutes
    ref_az, ref_el = _independent_azel(line1, line2, t, site)
    off = _sky_separation_deg(az, el, ref_az, ref_el)
    assert off.max() < 0.5, (off.max(), t[np.argmax(off)] - t_from, np.percentile(off, [50, 90, 99]))
    assert result["efficiency"] > 0.9, result  # the sim's beam is the rotator's: the signal was kept
