"""Unit tests of the shared physics: the beam (shared.physics.beam), the paper's noise
profiles (shared.physics.noise) and the servo and timing models (shared.physics.servo)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from shared.physics import beam
from shared.config import SimConfig
from shared.physics.noise import NoiseModel
from shared.physics.servo import AxisRates, TimingModel, position_at, slew_time

N = 20000


def noise(seed: int = 7, **changes) -> NoiseModel:
    return NoiseModel(dataclasses.replace(SimConfig(), **changes), np.random.default_rng(seed))


# =============================================================== beam

@pytest.mark.parametrize("bw", [0.5, 2.0, 7.0])
def test_gain_is_one_on_axis_and_half_at_half_the_beamwidth(bw):
    assert beam.gain(0.0, bw) == 1.0
    assert beam.gain(bw / 2, bw) == pytest.approx(0.5, rel=1e-12)
    assert beam.gain(-bw / 2, bw) == pytest.approx(0.5, rel=1e-12)


def test_gain_falls_monotonically_and_symmetrically():
    d = np.linspace(0.0, 6.0, 601)
    g = beam.gain(d, 2.0)
    assert isinstance(g, np.ndarray) and g.shape == d.shape
    assert np.all(np.diff(g) < 0)
    assert np.all((g > 0) & (g <= 1))
    np.testing.assert_array_equal(beam.gain(-d, 2.0), g)
    assert beam.gain(2.0, 2.0) == pytest.approx(1 / 16)  # one full width off: 0.5 ** 4


def test_log_gain_curvature_matches_the_gain():
    k = beam.log_gain_curvature(2.0)
    for d in (0.1, 0.7, 1.9):
        assert math.log(beam.gain(d, 2.0)) == pytest.approx(-k * d * d, rel=1e-12)


# =============================================================== noise (paper-additive)

def test_additive_pointing_offsets_are_uniform_within_the_table4_error():
    a = SimConfig().pointing_error
    assert a == 0.01
    commanded = np.tile([30.0, -20.0], (N, 1))
    off = noise().true_position(commanded) - commanded
    assert off.shape == (N, 2)
    for axis in (0, 1):
        o = off[:, axis]
        assert abs(o.mean()) < 2e-4
        assert -a <= o.min() < -0.999 * a
        assert a * 0.999 < o.max() <= a
        assert o.std() == pytest.approx(a / math.sqrt(3), rel=0.02)
    # the two axes draw independently
    assert abs(np.corrcoef(off[:, 0], off[:, 1])[0, 1]) < 0.03


def test_additive_offset_does_not_depend_on_the_angle():
    # Additive: the same spread at 1 deg and at 80 deg.
    small = noise(1).true_position(np.full((N, 2), 1.0)) - 1.0
    large = noise(2).true_position(np.full((N, 2), 80.0)) - 80.0
    assert large.std() == pytest.approx(small.std(), rel=0.05)


def test_mean_2d_pointing_offset_is_that_of_a_uniform_square():
    # E|d| over a square of half side a is 0.7652 a (0.00765 deg at a = 0.01).
    commanded = np.zeros((N, 2))
    off = noise(11).true_position(commanded)
    d = np.hypot(off[:, 0], off[:, 1])
    assert d.mean() == pytest.approx(0.7652 * 0.01, rel=0.02)
    assert d.max() <= 0.01 * math.sqrt(2)


def test_encoder_reading_uses_the_encoder_error():
    true = np.tile([12.0, 34.0], (N, 1))
    off = noise(3).encoder_reading(true) - true
    a = SimConfig().encoder_error
    assert np.all(np.abs(off) <= a)
    assert off.std() == pytest.approx(a / math.sqrt(3), rel=0.03)


def test_noise_is_reproducible_for_a_seed():
    c = np.array([10.0, 20.0])
    a = noise(5).true_position(c)
    b = noise(5).true_position(c)
    c2 = noise(6).true_position(c)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c2)


# =============================================================== noise (paper-multiplicative)

def test_multiplicative_profile_scales_with_the_value():
    nm = noise(9, noise_profile="paper-multiplicative")
    assert nm.multiplicative
    values = np.tile([10.0, 40.0], (N, 1))
    out = nm.true_position(values)
    ratio = out / values - 1.0
    assert np.all(np.abs(ratio) <= 0.01 + 1e-12)
    assert ratio.std() == pytest.approx(0.01 / math.sqrt(3), rel=0.03)
    off = out - values
    # 4x the angle, 4x the error
    assert off[:, 1].std() / off[:, 0].std() == pytest.approx(4.0, rel=0.05)
    # zero stays exactly zero
    np.testing.assert_array_equal(nm.true_position(np.zeros(2)), np.zeros(2))


# =============================================================== signal factor (Eq. 6)

def test_signal_factor_is_uniform_between_snr_acc_and_one():
    f = noise(13).signal_factor(size=N)
    assert f.shape == (N,)
    assert f.min() >= 0.95 and f.max() <= 1.0
    assert f.min() < 0.951 and f.max() > 0.999
    assert f.mean() == pytest.approx(0.975, abs=5e-4)
    assert f.std() == pytest.approx(0.05 / math.sqrt(12), rel=0.03)
    assert isinstance(noise(13).signal_factor(), float)


def test_signal_factor_follows_snr_acc():
    f = noise(14, snr_acc=0.5).signal_factor(size=N)
    assert f.min() >= 0.5 and f.mean() == pytest.approx(0.75, abs=3e-3)


# =============================================================== servo

def test_slew_time_is_set_by_the_slower_axis():
    rates = AxisRates(0.1, 0.5)
    assert slew_time((0, 0), (3.0, 1.0), rates) == pytest.approx(30.0)      # X: 30 s, Y: 2 s
    assert slew_time((0, 0), (0.5, 10.0), rates) == pytest.approx(20.0)     # X: 5 s,  Y: 20 s
    assert slew_time((5, -5), (2.0, -4.0), rates) == pytest.approx(30.0)    # direction does not matter
    assert slew_time((1, 1), (1, 1), rates) == 0.0


def test_position_at_moves_each_axis_at_its_rate_then_holds():
    rates = AxisRates(0.1, 0.5)
    start, end = (0.0, 0.0), (3.0, -1.0)
    np.testing.assert_allclose(position_at(start, end, rates, 0.0), start)
    np.testing.assert_allclose(position_at(start, end, rates, -5.0), start)
    np.testing.assert_allclose(position_at(start, end, rates, 1.0), (0.1, -0.5))
    np.testing.assert_allclose(position_at(start, end, rates, 4.0), (0.4, -1.0))  # Y arrived and holds
    np.testing.assert_allclose(position_at(start, end, rates, 30.0), end)
    np.testing.assert_allclose(position_at(start, end, rates, 1e6), end)          # no overshoot


def test_position_at_agrees_with_slew_time():
    rates = AxisRates(0.15, 0.30)
    start, end = (-4.0, 7.0), (2.0, -3.0)
    t = slew_time(start, end, rates)
    np.testing.assert_allclose(position_at(start, end, rates, t), end)
    assert not np.allclose(position_at(start, end, rates, 0.99 * t), end)


def test_axis_rates_limit_takes_the_slower_of_each_axis():
    assert AxisRates(1.0, 0.05).limit(AxisRates(0.1, 0.3)) == AxisRates(0.1, 0.05)


# =============================================================== timing models

def paper_timing(**changes) -> TimingModel:
    return TimingModel(dataclasses.replace(SimConfig(), timing="paper", **changes))


def test_paper_timing_small_move_takes_its_share_of_the_moving_period():
    tm = paper_timing()
    rates = tm.servo_rates
    assert tm.cfg.moving_period_s / tm.cfg.moves_per_step == 2.5
    for end in ((0.01, 0.0), (1.0, 1.0), (-1.0, 0.3), (5.0, -5.0)):  # up to paper_slew_deg
        assert tm.move_duration((0.0, 0.0), end, rates) == pytest.approx(2.5)
    assert paper_timing(moves_per_step=2).move_duration((0, 0), (1, 1), rates) == pytest.approx(5.0)


def test_paper_timing_long_move_takes_what_the_axes_need():
    tm = paper_timing()
    rates = tm.servo_rates
    assert rates == AxisRates(0.1, 0.1)
    assert tm.move_duration((0.0, 0.0), (20.0, 1.0), rates) == pytest.approx(200.0)
    assert tm.move_duration((0.0, 0.0), (0.0, -70.0), rates) == pytest.approx(700.0)
    assert tm.move_duration((0.0, 0.0), (5.01, 0.0), rates) == pytest.approx(50.1)
    # the threshold follows paper_slew_deg
    assert paper_timing(paper_slew_deg=1.0).move_duration((0, 0), (2.0, 0), rates) == pytest.approx(20.0)


def test_paper_timing_dwell_is_as_requested():
    tm = paper_timing()
    assert tm.cfg.dwell_s == 1.0
    assert tm.dwell_duration(1.0) == 1.0
    assert tm.dwell_duration(2.5) == 2.5


def test_servo_timing_is_distance_over_rate_plus_settle():
    tm = TimingModel(dataclasses.replace(SimConfig(), timing="servo", servo="table2", settle_s=2.0))
    rates = tm.servo_rates
    assert rates == AxisRates(0.15, 0.30)
    assert tm.move_duration((0, 0), (1.5, 1.5), rates) == pytest.approx(10.0 + 2.0)   # X is slower
    assert tm.move_duration((0, 0), (0.3, 6.0), rates) == pytest.approx(20.0 + 2.0)   # Y is slower
    assert tm.move_duration((0, 0), (0.015, 0.0), rates) == pytest.approx(0.1 + 2.0)  # no 2.5 s floor
    assert tm.move_duration((1, 1), (1, 1), rates) == 0.0                             # no move, no settle


def test_servo_timing_table4_preset():
    tm = TimingModel(dataclasses.replace(SimConfig(), timing="servo"))
    assert tm.servo_rates == AxisRates(0.1, 0.1)
    assert tm.move_duration((0, 0), (1.0, 0.0), tm.servo_rates) == pytest.approx(10.0)
