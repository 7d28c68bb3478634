"""The Kalman frontier for a target with no ephemeris (shared/physics/tracking_bound.py)."""

import math

import numpy as np
import pytest

from shared.physics import beam
from shared.physics.tracking_bound import (bound, frontier, random_walk_accel_psd, scan_variance)

Q = random_walk_accel_psd(0.01, 600.0)


def _monte_carlo(radius, scan_every, steps=3000, tracks=40, seed=3):
    """The model the bound describes, simulated: a white-acceleration walk per axis, a noisy scan
    every `scan_every` steps, the filter's prediction to the aim, the aim's jitter; 2-D MAE."""
    rng = np.random.default_rng(seed)
    T, L = 14.0, 7.0
    R = scan_variance(radius)
    F = np.array([[1, T], [0, 1.0]])
    Qs = Q * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]])
    chol = np.linalg.cholesky(Qs)
    n = 2 * tracks  # every axis of every track is one independent 1-D problem
    x = np.zeros((n, 2))
    s = np.zeros((n, 2))
    P = np.diag([1.0, 1e-2])
    errs = []
    for i in range(steps):
        x = x @ F.T + rng.standard_normal((n, 2)) @ chol.T
        s = s @ F.T
        P = F @ P @ F.T + Qs
        if i % scan_every == 0:
            z = x[:, 0] + rng.standard_normal(n) * math.sqrt(R)
            K = P[:, 0] / (P[0, 0] + R)
            s = s + np.outer(z - s[:, 0], K)
            P = P - np.outer(K, P[0])
        # the truth at the aim, L later, against the prediction there
        a_true = x[:, 0] + L * x[:, 1] + rng.standard_normal(n) * math.sqrt(Q * L**3 / 3)
        a_est = s[:, 0] + L * s[:, 1]
        e = a_true - a_est + rng.uniform(-0.01, 0.01, n)
        if i > 200:
            errs.append(np.hypot(e[:tracks], e[tracks:]))
    return float(np.mean(errs))


@pytest.mark.parametrize("radius,every", [(0.5, 1), (1.0, 1), (0.7, 2)])
def test_bound_is_the_simulated_kalman_filter(radius, every):
    p = bound(radius, accel_psd=Q, step_s=14.0, lead_s=7.0, scan_every=every)
    assert p.mae_deg == pytest.approx(_monte_carlo(radius, every), rel=0.04)


def test_frontier_trades_signal_for_error():
    pts = frontier(np.arange(0.3, 1.05, 0.1), scan_every=(1,), accel_psd=Q, step_s=14.0, lead_s=7.0)
    maes = [p.mae_deg for p in pts]
    effs = [p.efficiency for p in pts]
    assert all(a > b for a, b in zip(maes, maes[1:]))   # wider scans: less error...
    assert all(a > b for a, b in zip(effs, effs[1:]))   # ...and less signal
    # The paper's half-power scans keep about 5/8 of the signal (three dwells at 0.5, one at ~1).
    assert effs[-1] == pytest.approx((3 * 0.5 + 1) / 4, abs=0.01)
    assert beam.gain(1.0, 2.0) == pytest.approx(0.5)


@pytest.mark.slow
def test_random_walk_target_lies_beyond_the_frontier():
    """BENCHMARKS.md's reading of the random-walk target (>= 0.88 signal at <= 0.03 deg): no point
    of the frontier, at any radius or scan interval, has both."""
    pts = frontier(np.linspace(0.2, 1.5, 40), accel_psd=Q, step_s=14.0, lead_s=7.0)
    assert not any(p.efficiency >= 0.88 and p.mae_deg <= 0.03 for p in pts)
    # and scanning every step is the best way to spend the signal
    best_at_088 = min(p.mae_deg for p in pts if p.efficiency >= 0.88)
    assert best_at_088 == min(p.mae_deg for p in pts if p.efficiency >= 0.88 and p.scan_every == 1)


def test_the_receiver_estimator_adds_its_variance_at_the_scan_points_snr():
    k = beam.log_gain_curvature(2.0)
    for db, r in ((30.0, 0.5), (12.0, 0.5), (12.0, 1.0)):
        peak = 10 ** (db / 10)
        snr_at_scan = peak * beam.gain(r, 2.0)
        by_hand = 2 / (2048 * snr_at_scan) / (4 * k * k * 1.5 * r * r)
        assert scan_variance(r, peak_snr_linear=peak) - scan_variance(r) == pytest.approx(by_hand, rel=1e-9)
    # At 30 dB it hardly moves the frontier; at 12 dB the half-power scan's MAE grows by about 10 %.
    at = dict(accel_psd=Q, step_s=14.0, lead_s=7.0)
    plain, hi, lo = (bound(1.0, **at, **extra).mae_deg for extra in ({}, dict(peak_snr_linear=1000.0),
                                                                       dict(peak_snr_linear=10 ** 1.2)))
    assert hi / plain == pytest.approx(1.0, abs=0.01)
    assert 1.05 < lo / plain < 1.15


@pytest.mark.slow
def test_at_12_db_matching_the_half_power_scans_error_costs_their_signal():
    """BENCHMARKS.md's reading of the 12 dB target on random-walk (an MAE no worse than fit's):
    on the frontier, an error as low as the half-power scan's keeps no more signal than it does."""
    pts = frontier(np.linspace(0.2, 1.5, 60), accel_psd=Q, step_s=14.0, lead_s=7.0, peak_snr_linear=10 ** 1.2)
    half_power = bound(1.0, accel_psd=Q, step_s=14.0, lead_s=7.0, peak_snr_linear=10 ** 1.2)
    as_good = [p for p in pts if p.mae_deg <= half_power.mae_deg]
    assert as_good and max(p.efficiency for p in as_good) <= half_power.efficiency + 1e-9


@pytest.mark.parametrize("kwargs", [dict(radius_deg=0.0), dict(radius_deg=0.5, scan_every=0),
                                    dict(radius_deg=float("nan"))])
def test_bad_arguments_are_refused(kwargs):
    args = dict(accel_psd=Q, step_s=14.0, lead_s=7.0) | kwargs
    with pytest.raises(ValueError, match="the bound needs"):
        bound(args.pop("radius_deg"), **args)
