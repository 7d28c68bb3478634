"""One step protocol and one physics for the session and the training environment: the step's
layout (agent_svc/step.py), the move times (shared/physics/servo.py TimingModel.move_durations) and the
random walk (shared/physics/random_walk.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent_svc.step import STEP_DWELLS, StepLayout, first_lead_s, paper_step_s, reaims
from shared.physics import coords, random_walk
from shared.config import MountConfig, SimConfig
from shared.physics.observation import scan_offsets_uv
from shared.physics.servo import AxisRates, TimingModel

MOUNT = MountConfig(x_min_deg=-30.0, x_max_deg=40.0, y_min_deg=-20.0, y_max_deg=10.0)


def test_a_step_is_four_dwells_and_the_paper_step_is_fourteen_seconds():
    sim = SimConfig()
    assert STEP_DWELLS == 4 and paper_step_s(sim) == pytest.approx(14.0) and first_lead_s(sim) == pytest.approx(3.0)
    assert [reaims(n) for n in (0, 3)] == [3, 0]
    assert list(reaims(np.array([3, 0, 3]))) == [0, 3, 0]


def test_dwells_stay_within_the_mounts_limits_and_the_largest_step():
    layout = StepLayout.of(MOUNT, max_step_deg=1.0)
    xy = np.array([[50.0, -25.0], [0.0, 0.0], [-31.0, 11.0]])
    np.testing.assert_array_equal(layout.clamp(xy), [[40.0, -20.0], [0.0, 0.0], [-30.0, 10.0]])
    origin = np.array([[39.5, 0.0], [0.0, 0.0], [0.0, 9.8]])
    np.testing.assert_array_equal(layout.limit(origin, np.array([[45.0, -3.0], [0.2, 0.3], [0.0, 20.0]])),
                                  [[40.5, -1.0], [0.2, 0.3], [0.0, 10.8]])
    np.testing.assert_array_equal(layout.on_estimate(origin, np.array([[45.0, -3.0], [0.2, 0.3], [0.0, 20.0]])),
                                  [[40.0, -1.0], [0.2, 0.3], [0.0, 10.0]])


def test_scan_points_are_the_circle_turned_by_the_rotation_and_clamped():
    layout = StepLayout.of(MOUNT, max_step_deg=1.0)
    centre = np.array([[5.0, 0.0], [5.0, 0.0], [39.8, 9.9]])
    points = layout.scan_points(centre, np.array([0.5, 0.5, 0.5]), np.array([0.0, 120.0, 0.0]))
    assert points.shape == (3, 3, 2)
    uv = scan_offsets_uv(0.5)
    want = np.stack(coords.from_local_offsets(5.0, 0.0, uv[:, 0], uv[:, 1]), axis=-1)
    np.testing.assert_array_equal(points[0], want)  # no rotation: the paper's three points, exactly
    # Turned by 120 deg the pattern maps onto itself, one point on.
    np.testing.assert_allclose(points[1], np.roll(want, -1, axis=0), atol=1e-12)
    sep = coords.separation_deg(points[0, :, 0], points[0, :, 1], 5.0, 0.0)
    np.testing.assert_allclose(sep, 0.5, rtol=1e-4)  # (offsets in the tangent plane)
    assert points[2, :, 0].max() <= 40.0 and points[2, :, 1].max() <= 10.0  # the corner of the range


def test_the_environment_takes_its_limits_from_the_configuration():
    from trainer_svc.env import EnvConfig
    from trainer_svc.gym_env import make_batch

    cfg = EnvConfig(mode="scheduled", reward="signal", mount=MOUNT, start_offset_deg=0.0)
    b = make_batch(32, cfg, seed=3)
    b.reset()
    seen = []
    dwell = b._dwell
    b._dwell = lambda commanded, t_mid: (seen.append(commanded.copy()), dwell(commanded, t_mid))[1]
    for _ in range(20):
        b.step(np.ones((32, 2)))
    seen = np.concatenate(seen)
    assert seen[:, 0].min() >= -30.0 and seen[:, 0].max() <= 40.0
    assert seen[:, 1].min() >= -20.0 and seen[:, 1].max() <= 10.0
    assert (seen[:, 0] == 40.0).any() or (seen[:, 0] == -30.0).any() or (seen[:, 1] == 10.0).any()


def test_move_durations_per_dish_timing_and_deadband():
    sim = dataclasses.replace(SimConfig(), settle_s=0.5, paper_slew_deg=5.0)
    tm = TimingModel(sim)
    start = np.zeros((4, 2))
    end = np.array([[1.0, 0.5], [1.0, 0.5], [0.0001, 0.0], [8.0, 0.0]])
    rates = (0.1, 0.05)
    got = tm.move_durations(start, end, rates, servo=np.array([True, False, True, False]), deadband_deg=0.0005)
    # servo: the slower axis (10 s either way) and settling; paper: its share of the moving period;
    # within the deadband: no move; a long slew in paper timing: what the axes need.
    np.testing.assert_allclose(got, [10.5, sim.moving_period_s / sim.moves_per_step, 0.0, 80.0])
    # One dish is the batch's n = 1, in the configuration's own timing.
    assert tm.move_duration((0, 0), (1.0, 0.5), AxisRates(*rates)) == got[1]
    servo = TimingModel(dataclasses.replace(sim, timing="servo"))
    assert servo.move_duration((0, 0), (1.0, 0.5), AxisRates(*rates)) == got[0]


def test_the_walk_steps_alike_on_floats_and_on_arrays_and_heads_home_beyond_its_bound():
    rng = np.random.default_rng(4)
    p = rng.uniform(-70, 70, 64)
    v = rng.normal(0, 0.02, 64)
    kick = rng.normal(0, 0.001, 64)
    a, a_home, _ = random_walk.coefficients(np.full(64, 3.5), 600.0)
    pa, va = random_walk.step(p, v, kick, a, a_home, 3.5, 0.05, 60.0)
    for i in range(64):  # the simulator's path runs on plain floats: the same numbers
        pf, vf = random_walk.step(float(p[i]), float(v[i]), float(kick[i]), float(a[i]), float(a_home[i]), 3.5,
                                  0.05, 60.0)
        assert (pf, vf) == (pa[i], va[i])
    out = np.abs(p) > 60.0
    assert out.any() and (~out).any()
    # Beyond the bound the velocity is pulled towards heading back in (never past the top speed).
    homeward = -np.sign(p) * 0.025
    assert np.all(np.abs(va[out] - homeward[out]) <= np.abs(v[out] + kick[out] - homeward[out]) + 1e-12)
    assert np.abs(va).max() <= 0.05
