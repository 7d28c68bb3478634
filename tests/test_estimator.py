"""Unit tests of sdr_svc.estimator: dwell SNR from IQ samples, with and without an averaged noise floor."""

from __future__ import annotations

import dataclasses

import math

import numpy as np
import pytest

from sdr_svc.estimator import SnrEstimate, SnrEstimator, estimate_snr
from shared.physics.snr import SNR_FLOOR

N = 2048
BIN = 256


def carrier_plus_noise(rng: np.random.Generator, snr_db: float | None, n: int = N, k: int = BIN,
                       noise_power: float = 1.0) -> np.ndarray:
    """A carrier of power snr * noise_power on FFT bin k (random phase) plus complex Gaussian noise."""
    noise = (rng.standard_normal(n) + 1j * rng.standard_normal(n)) * math.sqrt(noise_power / 2)
    if snr_db is None:
        return noise.astype(np.complex64)
    amp = math.sqrt(10 ** (snr_db / 10) * noise_power)
    carrier = amp * np.exp(1j * (2 * np.pi * k * np.arange(n) / n + rng.uniform(0, 2 * np.pi)))
    return (carrier + noise).astype(np.complex64)


@pytest.mark.parametrize("snr_db", [10.0, 20.0, 30.0])
def test_estimate_snr_recovers_the_snr(snr_db):
    rng = np.random.default_rng(int(snr_db))
    truth = 10 ** (snr_db / 10)
    est = [estimate_snr(carrier_plus_noise(rng, snr_db), BIN) for _ in range(40)]
    rel = np.array([e.snr_linear / truth - 1 for e in est])
    assert np.max(np.abs(rel)) < 0.10           # every dwell within 10 %
    assert abs(rel.mean()) < 0.02               # unbiased to 2 %
    assert all(e.carrier_bin == BIN for e in est)
    for e in est:
        assert e.snr_db == pytest.approx(10 * math.log10(e.snr_linear))
        assert e.noise_power == pytest.approx(1.0, rel=0.15)
        assert e.carrier_power == pytest.approx(truth, rel=0.10)


def test_estimate_snr_does_not_depend_on_the_noise_scale():
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    a = estimate_snr(carrier_plus_noise(rng_a, 20.0, noise_power=1.0), BIN)
    b = estimate_snr(carrier_plus_noise(rng_b, 20.0, noise_power=400.0), BIN)
    assert b.snr_linear == pytest.approx(a.snr_linear, rel=1e-4)
    assert b.noise_power == pytest.approx(400.0 * a.noise_power, rel=1e-4)


def test_carrier_off_the_nominal_bin_is_found_within_the_search_window():
    rng = np.random.default_rng(4)
    iq = carrier_plus_noise(rng, 25.0, k=BIN + 2)
    est = estimate_snr(iq, BIN, search_bins=2)
    assert est.carrier_bin == BIN + 2
    assert est.snr_db == pytest.approx(25.0, abs=0.3)
    # outside the window it is not found
    assert estimate_snr(iq, BIN, search_bins=1).snr_db < 0.0


def test_given_noise_floor_is_used_instead_of_the_blocks_own():
    rng = np.random.default_rng(5)
    iq = carrier_plus_noise(rng, 30.0)
    own = estimate_snr(iq, BIN)
    half = estimate_snr(iq, BIN, noise_floor=own.noise_power / 2)
    assert half.snr_linear == pytest.approx(2 * own.snr_linear, rel=0.01)
    assert half.noise_power == own.noise_power  # reports the block's own floor


def test_averaged_floor_makes_dwell_snr_precise_at_27_db():
    # The paper's measuring factor U(0.95, 1) has sd 0.05 / sqrt(12) = 1.4 %; the receiver must
    # add much less than that, so that factor survives into the measured SNR.
    rng = np.random.default_rng(27)
    truth = 10 ** 2.7
    est = SnrEstimator(BIN, search_bins=2, floor_dwells=256)
    rel = np.array([est(carrier_plus_noise(rng, 27.0)).snr_linear / truth - 1 for _ in range(800)])
    settled = rel[64:]
    assert settled.std() < 0.005
    assert abs(settled.mean()) < 0.005
    assert est.n == 800 and est.floor == pytest.approx(1.0, rel=0.01)


def test_one_dwells_own_floor_is_not_precise_enough():
    # What the averaged floor fixes: a single dwell's floor is off by ~1/sqrt(N) ~ 2.2 %.
    rng = np.random.default_rng(28)
    truth = 10 ** 2.7
    rel = np.array([estimate_snr(carrier_plus_noise(rng, 27.0), BIN).snr_linear / truth - 1
                    for _ in range(400)])
    assert rel.std() > 0.01


def test_estimator_with_one_floor_dwell_uses_each_dwells_own_floor():
    rng_a, rng_b = np.random.default_rng(6), np.random.default_rng(6)
    est = SnrEstimator(BIN, floor_dwells=1)
    for _ in range(5):
        a = est(carrier_plus_noise(rng_a, 20.0))
        b = estimate_snr(carrier_plus_noise(rng_b, 20.0), BIN)
        assert a.flags is not None and not a.flags.any  # clean: flagged, found nothing, the same estimate
        assert dataclasses.replace(a, flags=None) == b


def test_estimator_reset_forgets_the_floor():
    rng = np.random.default_rng(7)
    est = SnrEstimator(BIN)
    est(carrier_plus_noise(rng, 20.0, noise_power=100.0))
    assert est.floor == pytest.approx(100.0, rel=0.15)
    est.reset()
    assert est.floor is None and est.n == 0
    first = est(carrier_plus_noise(rng, 20.0, noise_power=1.0))
    assert est.floor == pytest.approx(1.0, rel=0.15)
    assert first.snr_db == pytest.approx(20.0, abs=0.5)


def test_estimator_carrier_bin_override():
    rng = np.random.default_rng(8)
    iq = carrier_plus_noise(rng, 25.0, k=100)
    assert SnrEstimator(BIN, search_bins=0)(iq).snr_db < 0.0
    assert SnrEstimator(BIN, search_bins=0)(iq, carrier_bin=100).snr_db == pytest.approx(25.0, abs=0.5)


def test_no_carrier_gives_a_low_floored_snr():
    rng = np.random.default_rng(9)
    for _ in range(200):
        e = estimate_snr(carrier_plus_noise(rng, None), BIN)
        assert isinstance(e, SnrEstimate)
        assert e.snr_linear >= SNR_FLOOR
        assert e.snr_db <= -5.0
        assert math.isfinite(e.snr_db)


def test_a_strong_tone_elsewhere_does_not_raise_the_noise_floor():
    # Interference far from the carrier bin must not be counted as noise (the floor is robust),
    # and with no carrier on its bin the SNR stays at the noise level.
    rng = np.random.default_rng(10)
    iq = carrier_plus_noise(rng, 40.0, k=BIN + 500)
    e = estimate_snr(iq, BIN)
    assert e.noise_power == pytest.approx(1.0, rel=0.1)
    assert e.snr_db <= -5.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, complex(0, math.nan)])
def test_non_finite_samples_raise(bad):
    iq = carrier_plus_noise(np.random.default_rng(11), 20.0).astype(np.complex128)
    iq[17] = bad
    with pytest.raises(ValueError, match="NaN"):
        estimate_snr(iq, BIN)
    with pytest.raises(ValueError):
        SnrEstimator(BIN)(iq)


@pytest.mark.parametrize("n", [0, 1, 15])
def test_too_few_samples_raise(n):
    with pytest.raises(ValueError, match="at least 16"):
        estimate_snr(np.ones(n, dtype=np.complex64), 1)


def test_sixteen_samples_are_enough():
    rng = np.random.default_rng(12)
    e = estimate_snr(carrier_plus_noise(rng, 30.0, n=16, k=3), 3, search_bins=0, guard_bins=1)
    assert math.isfinite(e.snr_db) and e.carrier_bin == 3


def test_all_zero_block_is_not_reported_as_infinite_snr():
    zeros = np.zeros(N, dtype=np.complex64)
    try:
        e = estimate_snr(zeros, BIN)
    except ValueError:
        return  # rejecting the block is a fine answer too
    assert math.isfinite(e.snr_db) and e.snr_db <= -5.0
