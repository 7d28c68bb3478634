"""The Gaussian beam: gain as a function of the angle off the beam axis (paper Eq. 6)."""

from __future__ import annotations

import math

import numpy as np

FOUR_LN2 = 4.0 * math.log(2.0)


def gain(offset_deg, beamwidth_deg: float):
    """exp(-4 ln2 (D / BW)^2): 1 on axis, 0.5 at half the full width at half maximum."""
    d = np.asarray(offset_deg, dtype=float) / beamwidth_deg
    g = np.exp(-FOUR_LN2 * d * d)
    return float(g) if g.ndim == 0 else g


def log_gain_curvature(beamwidth_deg: float) -> float:
    """k in ln(gain) = -k D^2; used by fits of the beam in the log domain."""
    return FOUR_LN2 / (beamwidth_deg * beamwidth_deg)
