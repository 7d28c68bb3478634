"""What the receiver's SNR estimator reads, as statistics: shared by the SDR service's
estimator (sdr_svc/estimator.py, from real IQ samples) and the batched training
environment (trainer_svc/env.py, which draws the estimate without making samples)."""

from __future__ import annotations

import numpy as np

SNR_FLOOR = 1e-6  # linear; -60 dB: off the beam the estimate is floored here, never negative
# A dwell whose RFI quality (sdr.snr quality, sdr_svc/flagging.py) is below this is left out of a tracker's
# fit, as a dwell with no SNR: interference on the beacon, or most of the dwell excised.  An excised
# dwell's SNR is sound (the estimate is made without the flagged samples), so a quality of 0.9 counts.
QUALITY_MIN = 0.5


def doubted(snr_linear, quality):
    """The SNRs a tracker folds in (a float or an array): NaN where the dwell's quality is below
    QUALITY_MIN (every tracker leaves a NaN SNR out)."""
    return np.where(np.asarray(quality) >= QUALITY_MIN, snr_linear, np.nan)


def estimate_ln_variance(snr_linear, n_samples: int):
    """The variance of ln(estimate) that the carrier-noise cross term gives a dwell of N samples at
    a linear SNR: its relative error squared, 2 / (N SNR) (a float or an array; floored at SNR_FLOOR).
    It is what a tracker adds to its measuring noise: at 12 dB and 2048 samples 0.0079^2 on the beam's
    peak, 0.011^2 at its half-power circle, beside the paper's U(0.95, 1) factor's 0.0148^2."""
    return 2.0 / (n_samples * np.maximum(snr_linear, SNR_FLOOR))


def simulated_estimate(snr_linear: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """What estimate_snr reads for a true SNR, drawn without making the samples: the
    carrier-noise cross term gives a relative error of sqrt(2 / (N SNR)) (estimate_ln_variance);
    the averaged noise floor adds almost nothing; the floor is SNR_FLOOR."""
    s = np.asarray(snr_linear, dtype=float)
    est = s + np.sqrt(2.0 * s / n_samples) * rng.standard_normal(s.shape)
    return np.maximum(est, SNR_FLOOR)
