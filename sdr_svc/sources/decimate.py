"""From the device's rate down to the channel's: a windowed-sinc low-pass, then every D-th sample.

The estimator sees `samples_per_dwell` samples at `sample_rate_hz`; a device that cannot sample that
slowly (or whose filters are poor there) samples D times faster, and this keeps the band the channel
holds.  Reading `needed(n, D)` device samples gives exactly n channel samples with no filter edge.
"""

from __future__ import annotations

import numpy as np

TAPS_PER_FACTOR = 16  # filter length: 16 D + 1 taps (about 60 dB stop band with a Blackman window)


def taps(factor: int) -> np.ndarray:
    """Low-pass at 0.8 of the decimated Nyquist frequency, unit gain at DC."""
    n = TAPS_PER_FACTOR * factor + 1
    t = np.arange(n) - (n - 1) / 2
    h = np.sinc(0.8 * t / factor) * np.blackman(n)
    return (h / h.sum()).astype(np.float64)


def needed(n: int, factor: int) -> int:
    """Device samples that give n channel samples."""
    return n * factor if factor == 1 else n * factor + TAPS_PER_FACTOR * factor


def decimate(x: np.ndarray, n: int, factor: int) -> np.ndarray:
    """n channel samples (complex64) from `needed(n, factor)` device samples."""
    x = np.asarray(x)
    if factor == 1:
        return x[:n].astype(np.complex64)
    if x.size < needed(n, factor):
        raise ValueError(f"decimating by {factor} needs {needed(n, factor)} samples, got {x.size}")
    y = np.convolve(x, taps(factor), mode="valid")  # len = x.size - 16 D: no start-up transient
    return y[::factor][:n].astype(np.complex64)
