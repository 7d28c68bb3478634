"""The paper's zenith calibration in the simulated mount: absolute encoder midpoint, one increment,
back off the calibrated count, reset the incremental count."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import scenario_file, wait_until
from shared.scenario import load_scenario, replace_sim
from sim_svc.homing import ABS_COUNT_DEG, MICROSTEP_DEG, SIM_AXES, AxisInstall, absolute_count, home_axis
from sim_svc.world import World


@pytest.mark.parametrize("start", [-30.0, -0.2, 0.0, 0.0731, 0.1, 0.37, 45.0])
@pytest.mark.parametrize("install", SIM_AXES)
def test_homing_ends_on_the_zenith_to_a_micro_step_from_anywhere(start, install):
    run = home_axis(start, install, slew_rate_deg_s=0.1)
    assert abs(run.final_deg) <= MICROSTEP_DEG + 1e-12
    # The edge search never needs more than one absolute count of micro-steps.
    assert 0 < run.steps <= ABS_COUNT_DEG / MICROSTEP_DEG + 1
    assert run.seconds >= abs(start) / 0.1 * 0.5


def test_the_absolute_encoder_reads_its_midpoint_count_around_the_zenith():
    install = AxisInstall(0.0731)
    assert absolute_count(0.0, install) == 0 and absolute_count(0.0731 - 1e-9, install) == 0
    assert absolute_count(0.0731, install) == 1 and absolute_count(0.0731 - ABS_COUNT_DEG - 1e-9, install) == -1
    assert install.backoff_steps == 146


def _world(offset: float) -> World:
    sc = load_scenario("scenarios/paper-m33.toml")
    return World(replace_sim(sc, power_up_offset_deg=offset, encoder_error=0.0, pointing_error=0.0))


def test_a_world_reads_its_power_up_offset_until_it_homes():
    w = _world(0.37)
    pose = w.goto(10.0, -5.0, 1.0, 1.0)
    # The encoders say (10, -5); the axes are 0.37 deg short of it.
    assert (pose.axis1_enc_deg, pose.axis2_enc_deg) == pytest.approx((10.0, -5.0), abs=1e-9)
    np.testing.assert_allclose(w.true_axes, [10.0 - 0.37, -5.0 - 0.37], atol=1e-9)
    t0 = w.t
    pose = w.home()
    assert w.t > t0  # the calibration takes time on the sim clock
    np.testing.assert_allclose(w.true_axes, [0.0, 0.0], atol=MICROSTEP_DEG + 1e-12)
    assert (pose.axis1_enc_deg, pose.axis2_enc_deg) == pytest.approx(tuple(w.true_axes), abs=1e-12)
    # From now on the encoders tell the truth.
    pose = w.goto(10.0, -5.0, 1.0, 1.0)
    np.testing.assert_allclose(w.true_axes, [10.0, -5.0], atol=1e-9)


def test_the_mount_homes_the_simulated_dish_over_the_bus(memory, tmp_path):
    from shared.protocol.messages import Command

    path = scenario_file(tmp_path, sim={"power_up_offset_deg": 0.25, "encoder_error": 0.0, "pointing_error": 0.0})
    memory.service("sim", "--scenario", str(path), "--config", str(path))
    memory.service("mount", "--config", str(path))
    bus = memory.bus("homer")
    reply = bus.request(bus.keys.cmd("mount", "home"), Command(commander=bus.src), timeout=10.0)
    assert reply.accepted, reply

    def homed():
        st = bus.request(bus.keys.state("mount"), timeout=5.0).state
        return st if st["state"] == "IDLE" and st["reason"] == "home arrived" else None

    st = wait_until(homed, 60, "the mount's home")
    sim = bus.request(bus.keys.state("sim"), timeout=5.0).state
    assert sim["true_axes_deg"] == pytest.approx([0.0, 0.0], abs=MICROSTEP_DEG + 1e-12)
    assert (st["measured_x_deg"], st["measured_y_deg"]) == pytest.approx(tuple(sim["true_axes_deg"]), abs=1e-12)
