"""RFI flagging of one dwell's IQ, before its SNR is estimated.

Three looks at the dwell, each at its own resolution (docs/ARCHITECTURE.md "Interference"):

- **In time** (impulsive bursts: radar, ignition, switching supplies): the beacon is removed (its
  tone fitted by least squares and subtracted: without_beacon), and SumThreshold (Offringa et al. 2010, AOFlagger's method)
  runs over the residual's sample powers, normalised by their median: a window of m samples is
  flagged when its mean exceeds chi_m.  Each chi_m is the exact upper quantile of the mean of m
  exponential powers (noise) for a false-alarm rate of FALSE_ALARM per dwell and window size, so
  clean data is almost never flagged and the thresholds need no tuning.  Flagged samples are
  excised (zeroed) before the SNR is estimated.
- **In frequency** (narrowband carriers: a neighbour's transmitter, a harmonic, a drifting
  oscillator): the same SumThreshold along the residual's power spectrum (after the time excision).
  Flagged bins are left out of the noise floor.  Where flagged bins sit beside the beacon's, the
  interference under the beacon is about theirs: when it would move the beacon's power by more
  than CONTAMINATION_MAX, the beacon cannot be told from it, and the dwell's quality is 0.
- **Spectral kurtosis** (Nita and Gary 2010) over the residual's sub-block spectra:
  SK = ((M+1)/(M-1)) (M S2 / S1^2 - 1) per channel from M sub-blocks is 1 for Gaussian noise with
  variance about 4/M; what is left non-Gaussian after the excision (weak pulses below the time
  flag's reach, an intermittent carrier) lowers the quality by the fraction of channels out of
  bounds.

`quality` is in [0, 1]: 1 for a clean dwell, the kept fraction of the samples times the share of
SK channels in bounds, 0 when interference sits on the beacon.  What counts as "above 3 sigma"
for the flagger's precision and recall (tests/test_flagging.py) is an element whose interference power is at
least 3 standard deviations of the noise there: 3x the noise power of a sample for pulses, 3x the
noise power of a spectral bin for carriers.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

FALSE_ALARM = 1e-4     # per dwell and window size, on Gaussian noise
WINDOWS = (1, 2, 4, 8, 16, 32, 64)
SK_CHANNELS = 64       # sub-block length: the spectral kurtosis' channels
SK_MIN_BLOCKS = 8      # fewer sub-blocks than this: no SK (its variance 4/M is too wide)
# An SK channel is out of bounds below 1 - SK_LOW or above 1 + SK_HIGH sd (sqrt(4/M)): SK is bounded below and
# skewed up; at M = 32 (a 2,048-sample dwell) these are its 1e-5 quantiles on noise (Monte Carlo, 192,000 channels).
SK_LOW, SK_HIGH = 2.2, 11.0
BIN_DILATION = 0.2      # a flagged run of bins grows by this fraction of its width on each side
NEAR_BEACON_BINS = 2   # the bins beside the beacon's guard that tell what interference sits under it
MAX_TONES = 2             # carriers fitted and taken out with the beacon, at most
MIN_TONE_SEPARATION = 3.0  # bins: a carrier closer to the beacon is not fitted apart from it (at 2.6 the SNR was 5 % off)
FIT_TONE_ABOVE = 0.001    # interference that may move the beacon's power by more than this: fit the carrier out
CONTAMINATION_MAX = 0.01  # the beacon's power moved by more than this (1 %, under the paper's 1.4 % noise): quality 0


def _gamma_tail(m: int, x: float) -> float:
    """P(sum of m unit exponentials > x) = exp(-x) sum_{k<m} x^k / k!."""
    term, total = 1.0, 1.0
    for k in range(1, m):
        term *= x / k
        total += term
    return math.exp(-x) * total


@functools.lru_cache(maxsize=None)
def window_threshold(m: int, n: int, false_alarm: float = FALSE_ALARM) -> float:
    """chi_m: the mean of m noise powers (unit mean) exceeds it in some window of n with probability
    about false_alarm (union bound over the n windows: a little conservative)."""
    p = false_alarm / max(n, 1)
    lo, hi = 0.0, 10.0 * m + 60.0
    for _ in range(100):  # bisection on the sum; the tail falls monotonically
        mid = 0.5 * (lo + hi)
        if _gamma_tail(m, mid) > p:
            lo = mid
        else:
            hi = mid
    return hi / m


def sum_threshold(values: np.ndarray, flags: np.ndarray | None = None, windows=WINDOWS,
                  false_alarm: float = FALSE_ALARM) -> np.ndarray:
    """SumThreshold over a 1-D series of powers normalised to the noise's mean (1): every sample of
    a window of m whose mean exceeds chi_m is flagged.  Samples flagged already (`flags`, or by a
    smaller window) count as chi_m, as in AOFlagger, so a flagged burst does not flag its
    neighbours through larger windows."""
    v = np.asarray(values, dtype=float)
    n = v.size
    out = np.zeros(n, dtype=bool) if flags is None else flags.copy()
    c = None  # the running sums, recomputed only once a window has flagged something (rare on clean data)
    for m in windows:
        if m > n:
            break
        chi = window_threshold(m, n, false_alarm)
        if c is None or out.any():
            c = np.concatenate(([0.0], np.cumsum(np.where(out, chi, v) if out.any() else v)))
        hit = (c[m:] - c[:-m]) > chi * m  # window j covers samples j .. j+m-1
        if not hit.any():
            continue
        cover = np.zeros(n + 1)
        idx = np.flatnonzero(hit)  # distinct starts, and distinct ends
        cover[idx] += 1.0
        cover[idx + m] -= 1.0
        out |= np.cumsum(cover[:n]) > 0
    return out


def _normalised(power: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """Powers over the noise's mean, from their median (exponential: the median is ln 2 of the mean)."""
    ref = power if keep is None else power[keep]
    typical = float(np.median(ref)) / math.log(2.0) if ref.size else 0.0
    return power / typical if typical > 0 else np.zeros_like(power)


@dataclass(frozen=True)
class DwellFlags:
    """What the flagger found in one dwell."""

    time: np.ndarray         # bool per sample: excised
    bins: np.ndarray         # bool per spectral bin (the dwell's FFT): left out of the noise floor
    sk_out: float            # fraction of the SK channels out of bounds (nan: too few sub-blocks)
    beacon_hit: bool         # interference under the beacon, enough to move its power (contamination)
    quality: float
    tones: tuple[float, ...] = ()  # carriers fitted and taken out with the beacon (fractional FFT bins)

    @property
    def flagged_fraction(self) -> float:
        return float(np.mean(self.time)) if self.time.size else 0.0

    @property
    def flagged_bins(self) -> int:
        return int(np.count_nonzero(self.bins))

    @property
    def any(self) -> bool:
        return bool(self.time.any() or self.bins.any())


@functools.lru_cache(maxsize=8)
def beacon_tone(n: int, k: int) -> np.ndarray:
    """exp(2 pi i k t / n), t = 0 .. n-1: the beacon's tone at FFT bin k (read-only; cached per dwell shape)."""
    tone = np.exp(2j * np.pi * (k % n) * np.arange(n) / n)
    tone.flags.writeable = False
    return tone


def without_beacon(x: np.ndarray, beacon_bin: int, keep: np.ndarray | None,
                    tones: tuple[float, ...] = ()) -> tuple[np.ndarray, complex]:
    """The dwell minus its beacon (and the carriers at `tones`, fractional bins), and the beacon's
    amplitude: the tones fitted together by least squares to the kept samples (a burst in the fit
    would leave a tone in the residual everywhere; a carrier left in, its leakage under the beacon)."""
    n = x.size
    tone = beacon_tone(n, beacon_bin)
    if not tones:
        if keep is None:
            a = np.vdot(tone, x) / n
        else:
            k = int(np.count_nonzero(keep))
            a = np.vdot(tone[keep], x[keep]) / k if k else 0.0
        return x - a * tone, complex(a)
    t = np.arange(n)
    columns = np.stack([tone, *(np.exp(2j * np.pi * f * t / n) for f in tones)], axis=1)
    c = columns if keep is None else columns[keep]
    # The normal equations of a few tones (well conditioned: they are MIN_TONE_SEPARATION bins apart).
    amps = np.linalg.solve(c.conj().T @ c, c.conj().T @ (x if keep is None else x[keep]))
    return x - columns @ amps, complex(amps[0])


def carrier_frequency(spectrum: np.ndarray, j: int) -> float:
    """The fractional bin of a tone whose strongest FFT bin is j: Candan's estimator on the bins
    either side (unbiased for the rectangular window, to a few thousandths of a bin)."""
    n = spectrum.size
    a, b, c = spectrum[(j - 1) % n], spectrum[j % n], spectrum[(j + 1) % n]
    den = 2 * b - a - c
    if den == 0:
        return float(j)
    delta = float(np.real((a - c) / den)) * math.tan(math.pi / n) / (math.pi / n)
    return j + max(-0.5, min(0.5, delta))


def _dilate(flags: np.ndarray, fraction: float) -> np.ndarray:
    """Each flagged run grown by `fraction` of its length on both sides: the
    skirts of a carrier's leakage, just under the thresholds; a run of two or more by one element at least (AOFlagger's scale-invariant dilation)."""
    if not flags.any():
        return flags
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = flags.copy()
    n = flags.size
    for a, b in zip(starts, stops):
        grow = max(1 if b - a > 1 else 0, int(round(fraction * (b - a))))
        out[max(0, a - grow):min(n, b + grow)] = True
    return out


def flag_dwell(iq: np.ndarray, beacon_bin: int, guard_bins: int = 2, false_alarm: float = FALSE_ALARM,
               passes: int = 2) -> DwellFlags:
    """Flag one dwell whose beacon is at FFT bin `beacon_bin` (found by the estimator)."""
    x = np.asarray(iq).astype(complex)
    n = x.size
    time = np.zeros(n, dtype=bool)
    for _ in range(passes):  # the beacon refitted without the bursts found, then the bursts again
        residual, amplitude = without_beacon(x, beacon_bin, None if not time.any() else ~time)
        found = sum_threshold(_normalised(np.abs(residual) ** 2, ~time), time, false_alarm=false_alarm)
        if np.array_equal(found, time):
            break
        time = found
    notch = np.arange(beacon_bin - guard_bins, beacon_bin + guard_bins + 1) % n
    other = np.ones(n, dtype=bool)
    other[notch] = False
    keep = None if not time.any() else ~time
    n_kept = n - int(np.count_nonzero(time))
    tones: tuple[float, ...] = ()
    while True:
        spectrum = np.fft.fft(np.where(time, 0.0, residual))
        raw = np.abs(spectrum) ** 2
        typical = float(np.median(raw[other])) / math.log(2.0)
        bin_power = raw / typical if typical > 0 else np.zeros(n)
        bin_power[notch] = 1.0  # neutral: the beacon's own bins are not the interference's
        found = _dilate(sum_threshold(bin_power, false_alarm=false_alarm), BIN_DILATION)
        found[notch] = False
        bins = found if not tones else bins | found  # a carrier taken out keeps its bins flagged
        spoiled = contamination(found, bin_power, beacon_bin, guard_bins, amplitude, n_kept, typical)
        if spoiled <= FIT_TONE_ABOVE or len(tones) >= MAX_TONES:
            break
        # The interference under the beacon is a carrier's leakage where one stands out: fit it with the
        # beacon and take both out, then look again.
        j = int(np.argmax(np.where(found, bin_power, 0.0)))
        f = carrier_frequency(spectrum, j)
        peak = raw[j] >= max(raw[(j - 1) % n], raw[(j + 1) % n])  # raw: the notch's bins as they are
        if not peak or abs((f - beacon_bin + n / 2) % n - n / 2) < MIN_TONE_SEPARATION:
            break  # its peak under the beacon's guard (a skirt rising into it): nothing to tell them apart by
        tones += (f,)
        residual, amplitude = without_beacon(x, beacon_bin, keep, tones)
    beacon_hit = spoiled > CONTAMINATION_MAX
    sk_out = _sk_out_of_bounds(residual, time)
    kept_fraction = 1.0 - float(np.mean(time))
    sk_factor = 1.0 if math.isnan(sk_out) else 1.0 - sk_out
    quality = 0.0 if beacon_hit else kept_fraction * sk_factor
    return DwellFlags(time, bins, sk_out, beacon_hit, quality, tones)


def contamination(bins: np.ndarray, bin_power: np.ndarray, beacon_bin: int, guard_bins: int, amplitude: complex,
                  n_kept: int, typical: float) -> float:
    """How much interference at the beacon's bins may move its power (a fraction): the flagged bins
    beside the beacon's guard hold I (noise bins) of interference over the noise, which is about what
    sits under the beacon too, and a coherent I against the beacon's B moves its power by up to
    2 sqrt(I / B).  0 where nothing beside the beacon is flagged.  A strong carrier's leakage skirt
    reaches the beacon far below CONTAMINATION_MAX; a carrier in the beacon's bins does not."""
    n = bins.size
    beside = np.concatenate([np.arange(beacon_bin - guard_bins - NEAR_BEACON_BINS, beacon_bin - guard_bins),
                             np.arange(beacon_bin + guard_bins + 1, beacon_bin + guard_bins + NEAR_BEACON_BINS + 1)]) % n
    if not bins[beside].any():
        return 0.0
    excess = max(float(np.mean(bin_power[beside])) - 1.0, 0.0)
    beacon = n_kept * n_kept * abs(amplitude) ** 2 / typical if typical > 0 else 0.0
    return 2.0 * math.sqrt(excess / beacon) if beacon > 0 else math.inf


def _sk_out_of_bounds(residual: np.ndarray, time: np.ndarray) -> float:
    """The fraction of SK channels out of bounds (SK_LOW, SK_HIGH), over the sub-blocks with no excised sample."""
    n = residual.size
    blocks = n // SK_CHANNELS
    if blocks < SK_MIN_BLOCKS:
        return float("nan")
    r = residual[: blocks * SK_CHANNELS].reshape(blocks, SK_CHANNELS)
    clean = ~time[: blocks * SK_CHANNELS].reshape(blocks, SK_CHANNELS).any(axis=1)
    m = int(np.count_nonzero(clean))
    if m < SK_MIN_BLOCKS:
        return 1.0  # most of the dwell excised: nothing left to vouch for it
    p = np.abs(np.fft.fft(r[clean], axis=1)) ** 2
    s1, s2 = p.sum(axis=0), (p * p).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        sk = (m + 1) / (m - 1) * (m * s2 / (s1 * s1) - 1.0)
    sk[0] = 1.0  # a real receiver's DC offset (a steady spike at 0 Hz) is not interference
    sd = math.sqrt(4.0 / m)
    return float(np.mean(~((sk >= 1.0 - SK_LOW * sd) & (sk <= 1.0 + SK_HIGH * sd))))
