"""SNR of a dwell from its IQ samples: carrier power over the noise floor of a power spectrum.

With N samples of a carrier of power C on FFT bin k plus complex noise of power
sigma^2, |X[k]|^2 = N^2 C + (noise) and every other bin averages N sigma^2.  So

    sigma^2 ~ mean(|X[j]|^2, j away from k) / N
    C       ~ (|X[k]|^2 - N sigma^2) / N^2          SNR = C / sigma^2

The relative error of C is about sqrt(2 / (N * SNR)): 0.1 % at N = 2048 and
30 dB.  One dwell's noise floor, though, is a mean of N - 5 bins and is off by
1/sqrt(N) ~ 2.2 %, more than the paper's U(0.95, 1) measuring factor (sd
1.4 %).  The receiver's noise floor is a property of the receiver that drifts
slowly, so :class:`SnrEstimator` averages it over the last `floor_dwells`
dwells (0.14 % at 256), as a radiometer calibrates its system temperature;
then the paper profile's statistics survive the receiver (docs/ARCHITECTURE.md).
Off the beam the carrier sinks into the noise and the estimate is floored at a
small positive value rather than going negative.

With flagging on (`[receiver] flagging`, the default), each dwell is first searched for
interference (sdr_svc/flagging.py).  A clean dwell is estimated as above, to the bit; a flagged one
without its excised samples and bins: with n_k samples kept, the carrier's amplitude is the least
squares tone on them (fitted together with the carriers the flagger found beside it, whose leakage
would otherwise sit under it), C = |a|^2 - sigma^2 / n_k, and sigma^2 comes from the spectrum of
the kept samples with the beacon taken out (a gapped beacon's leakage would otherwise raise the
floor) and the flagged bins left out.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sdr_svc.flagging import DwellFlags, flag_dwell, without_beacon
from shared.physics.snr import SNR_FLOOR


@dataclass(frozen=True)
class SnrEstimate:
    snr_linear: float
    snr_db: float
    carrier_power: float
    noise_power: float
    carrier_bin: int
    flags: DwellFlags | None = None  # None: flagging off

    @property
    def flagged(self) -> float:
        return 0.0 if self.flags is None else self.flags.flagged_fraction

    @property
    def flagged_bins(self) -> int:
        return 0 if self.flags is None else self.flags.flagged_bins

    @property
    def quality(self) -> float:
        return 1.0 if self.flags is None else self.flags.quality


def estimate_snr(iq: np.ndarray, carrier_bin: int, search_bins: int = 2, guard_bins: int = 2,
                 noise_floor: float | None = None) -> SnrEstimate:
    """SNR of one block; with `noise_floor` (per-sample noise power) given, it is used instead of
    the block's own floor estimate."""
    x = np.asarray(iq)
    n = x.size
    if n < 16:
        raise ValueError(f"need at least 16 IQ samples, got {n}")
    if not np.all(np.isfinite(x)):
        raise ValueError("IQ samples contain NaN or infinity")
    power = np.abs(np.fft.fft(x)) ** 2
    lo, hi = carrier_bin - search_bins, carrier_bin + search_bins + 1
    window = np.arange(lo, hi) % n
    k = int(window[np.argmax(power[window])])
    mask = np.ones(n, dtype=bool)
    mask[np.arange(k - guard_bins, k + guard_bins + 1) % n] = False
    own_noise = _noise_per_sample(power[mask], n)
    if not own_noise > 0:
        raise ValueError("the IQ block has no noise power: is the receiver delivering samples?")
    noise = own_noise if noise_floor is None else noise_floor
    carrier = float((power[k] - n * noise) / (n * n))
    snr = max(carrier / noise, SNR_FLOOR)
    return SnrEstimate(snr, 10.0 * math.log10(snr), carrier, own_noise, k)


def _noise_per_sample(rest: np.ndarray, n: int) -> float:
    """The floor, per sample of n, from the bins that look like noise: a stray carrier elsewhere in
    the band (or off the search window) must not raise it.  Bin powers of noise are exponential,
    so their median is ln 2 of their mean.  0 where there is none."""
    typical = float(np.median(rest)) / math.log(2.0) if rest.size else 0.0
    return float(np.mean(rest[rest < 20.0 * typical])) / n if typical > 0 else 0.0


@dataclass(frozen=True)
class _Excised:
    """A block's estimate without its flagged samples and bins (module docstring), before a noise
    floor is chosen."""

    amplitude: complex
    own_noise: float
    n_kept: int
    carrier_bin: int
    flags: DwellFlags

    def at(self, noise_floor: float | None) -> SnrEstimate:
        noise = self.own_noise if noise_floor is None else noise_floor
        carrier = float(abs(self.amplitude) ** 2 - noise / self.n_kept)
        snr = max(carrier / noise, SNR_FLOOR)
        return SnrEstimate(snr, 10.0 * math.log10(snr), carrier, self.own_noise, self.carrier_bin, self.flags)


def _excised(iq: np.ndarray, carrier_bin: int, flags: DwellFlags, guard_bins: int = 2) -> _Excised:
    x = np.asarray(iq).astype(complex)
    n = x.size
    keep = ~flags.time
    n_kept = int(np.count_nonzero(keep))
    if n_kept < 16:
        raise ValueError(f"only {n_kept} of {n} IQ samples are left after the RFI flags")
    fitted, a = without_beacon(x, carrier_bin, keep, flags.tones)  # and the carriers the flagger fitted
    residual = np.where(keep, fitted, 0.0)
    power = np.abs(np.fft.fft(residual)) ** 2
    use = ~flags.bins
    use[np.arange(carrier_bin - guard_bins, carrier_bin + guard_bins + 1) % n] = False
    own_noise = _noise_per_sample(power[use], n_kept)
    if not own_noise > 0:
        raise ValueError("the IQ block has no noise power left after the RFI flags")
    return _Excised(a, own_noise, n_kept, carrier_bin, flags)


class SnrEstimator:
    """Dwell SNRs against a noise floor averaged over recent dwells."""

    def __init__(self, carrier_bin: int, search_bins: int = 2, floor_dwells: int = 256, flagging: bool = True):
        self.carrier_bin = carrier_bin
        self.search_bins = search_bins
        self.floor_dwells = max(1, floor_dwells)
        self.flagging = flagging
        self.floor: float | None = None
        self.n = 0

    def __call__(self, iq: np.ndarray, carrier_bin: int | None = None) -> SnrEstimate:
        k = self.carrier_bin if carrier_bin is None else carrier_bin
        own = estimate_snr(iq, k, self.search_bins)
        flags = flag_dwell(iq, own.carrier_bin) if self.flagging else None
        excised = _excised(iq, own.carrier_bin, flags) if flags is not None and flags.any else None
        if excised is not None:
            own = excised.at(None)
        # Running mean for the first dwells, then an exponential average over floor_dwells.
        self.n += 1
        w = 1.0 / min(self.n, self.floor_dwells)
        self.floor = own.noise_power if self.floor is None else (1 - w) * self.floor + w * own.noise_power
        if self.floor_dwells <= 1:
            out = own
        elif excised is not None:
            out = excised.at(self.floor)
        else:
            out = estimate_snr(iq, k, self.search_bins, noise_floor=self.floor)
        # A clean dwell's estimate carries the flagger's (empty) verdict too.
        return out if flags is None or out.flags is not None else dataclasses.replace(out, flags=flags)

    def reset(self) -> None:
        self.floor, self.n = None, 0
