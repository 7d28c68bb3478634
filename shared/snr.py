"""What the receiver's SNR estimator reads, as statistics: shared by the SDR service's
estimator (sdr_svc/estimator.py, from real IQ samples) and the batched training
environment (trainer_svc/env.py, which draws the estimate without making samples)."""

from __future__ import annotations

import numpy as np

SNR_FLOOR = 1e-6  # linear; -60 dB: off the beam the estimate is floored here, never negative


def simulated_estimate(snr_linear: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """What estimate_snr reads for a true SNR, drawn without making the samples: the
    carrier-noise cross term gives a relative error of sqrt(2 / (N SNR)); the averaged
    noise floor adds almost nothing; the floor is SNR_FLOOR."""
    s = np.asarray(snr_linear, dtype=float)
    est = s + np.sqrt(2.0 * s / n_samples) * rng.standard_normal(s.shape)
    return np.maximum(est, SNR_FLOOR)
