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
