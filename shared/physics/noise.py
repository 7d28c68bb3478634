"""The paper's noise models (Eq. 5 and 6), as named profiles.

Eq. 5 multiplies the commanded position by two uniform factors, one for the
controller and one for the encoder.  Read literally as a fraction of the
absolute angle it gives 0.2-0.4 deg errors at the paper's angles, more than
its own M33 result, so the default profile reads it additively:

    paper-additive:        true = commanded + U(-a_ctr, a_ctr)        [deg]
                           encoder = true + U(-a_enc, a_enc)          [deg]
    paper-multiplicative:  true = commanded * U(1 - a_ctr, 1 + a_ctr)
                           encoder = true * U(1 - a_enc, 1 + a_enc)

with a_ctr = the Table 4 pointing error (0.01) and a_enc the encoder error.
The controller error moves the dish (it is what the pointing error sees); the
encoder error is only in what the dish reports.  Eq. 6 scales the beam gain
by U(SNR_acc, 1) on every dwell.
"""

from __future__ import annotations

import math

import numpy as np

from shared.config import SimConfig


def measuring_ln_sd(snr_acc: float) -> float:
    """The sd of ln U(snr_acc, 1), Eq. 6's factor on a dwell's log SNR, to first order: its width over
    sqrt(12), relative to its mean (0.0148 at the paper's 0.95)."""
    return (1 - snr_acc) / math.sqrt(12) / ((1 + snr_acc) / 2)


class NoiseModel:
    """Draws the per-move and per-dwell random factors of one noise profile."""

    def __init__(self, cfg: SimConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.multiplicative = cfg.noise_profile == "paper-multiplicative"

    def _perturb(self, value: np.ndarray, amplitude: float) -> np.ndarray:
        u = self.rng.uniform(-amplitude, amplitude, size=np.shape(value))
        return value * (1.0 + u) if self.multiplicative else value + u

    def true_position(self, commanded_xy: np.ndarray) -> np.ndarray:
        """Where the controller really puts the axes for a commanded X/Y."""
        return self._perturb(np.asarray(commanded_xy, dtype=float), self.cfg.pointing_error)

    def encoder_reading(self, true_xy: np.ndarray) -> np.ndarray:
        """What the encoders report for the true X/Y."""
        return self._perturb(np.asarray(true_xy, dtype=float), self.cfg.encoder_error)

    def signal_factor(self, size=None):
        """U(SNR_acc, 1): the measuring accuracy factor on the beam gain."""
        return self.rng.uniform(self.cfg.snr_acc, 1.0, size=size)
