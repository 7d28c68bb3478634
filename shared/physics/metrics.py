"""Scores of a tracking session: the figures the issues and the paper quote."""

from __future__ import annotations

import math

import numpy as np

from shared.physics import beam
from shared.physics.noise import measuring_ln_sd


def error_stats(errors_deg) -> dict:
    """MAE, max, RMS and SD (population) of pointing errors in degrees; NaN entries are ignored."""
    e = np.asarray([v for v in errors_deg if v is not None and math.isfinite(v)], dtype=float)
    if e.size == 0:
        return {"mae_deg": None, "max_deg": None, "rms_deg": None, "sd_deg": None, "n": 0}
    return {"mae_deg": float(np.mean(np.abs(e))), "max_deg": float(np.max(np.abs(e))),
            "rms_deg": float(np.sqrt(np.mean(e * e))), "sd_deg": float(np.std(e)), "n": int(e.size)}


def mean_db(values_db) -> float | None:
    v = [x for x in values_db if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def on_source_efficiency(gains) -> float | None:
    """Mean beam gain over all dwells (scans included; paper timing's dwells are equally long):
    the fraction of the on-axis signal the observation collected, what scanning costs it."""
    g = [v for v in gains if v is not None and math.isfinite(v)]
    return float(np.mean(g)) if g else None


def loss_db(efficiency: float | None) -> float | None:
    """The signal lost, in dB (positive): -10 log10 of the efficiency."""
    if efficiency is None or not efficiency > 0:
        return None
    return float(-10.0 * math.log10(efficiency))


UNIFORM_SQUARE_MEAN_RADIUS = 0.7652  # E|d| for d uniform on a square of half side 1


def error_floor(pointing_error_deg: float, scan_radius_deg: float, snr_acc: float = 0.95,
                beamwidth_deg: float = 2.0) -> dict:
    """Estimates of the error floor: what perfect knowledge scores, and what one step's scan can tell.

    jitter: the controller puts the dish U(-a, a) off per axis (paper-additive), so even a perfect
        estimate scores E|d| = 0.7652 a in X/Y (on the sky the Y part shrinks by cos X, so a
        perfect tracker scores a little less: program on paper-m33 reaches 0.0062);
    per-step estimate: a log-domain fit of three points at radius r on a Gaussian beam with the
        measuring factor U(snr_acc, 1) locates the centre to a mean radial error of
        sqrt(pi/2) * sd_ln / (2 k r sqrt(1.5)), k = 4 ln2 / BW^2 (0.0109 deg at r = 1 deg); a
        tracker that averages over steps (a Kalman filter) does better than one step.
    """
    sd_ln = measuring_ln_sd(snr_acc)
    k = beam.log_gain_curvature(beamwidth_deg)
    per_step = math.sqrt(math.pi / 2) * sd_ln / (2 * k * scan_radius_deg * math.sqrt(1.5)) if scan_radius_deg else None
    return {"jitter_mae_deg": UNIFORM_SQUARE_MEAN_RADIUS * pointing_error_deg, "per_step_estimate_deg": per_step}
