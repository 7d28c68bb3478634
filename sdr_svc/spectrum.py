"""The hydrogen line's SNR from a dwell's IQ samples ([receiver] mode = "hi").

The dwell's N samples are cut into K = N // M segments of M = `channels`
samples; their power spectra are averaged (a rectangular window, so that the
channels of white noise are independent):

    P_j = (1 / K) sum_k |FFT(segment_k)_j|^2 / M       (channel j, power per sample)

A channel of receiver noise alone is exponential in each segment, so its
average over K segments is off by 1/sqrt(K): the radiometer equation, with
channel width fs / M and integration M K / fs.  A polynomial baseline B_j
(`baseline_order`) fitted to the channels outside the line's window (and
inside the band's outer sixteenths, where a real receiver's filters roll off),
averaged over the last `floor_dwells` dwells as the carrier's noise floor is,
is the receiver's noise spectrum; r_j = P_j / B_j - 1 is the line over the
noise (T_line / T_sys) in each channel.  The line's SNR is its integrated power
over the radiometer noise of the same L channels of the window:

    SNR = sum_window r_j / (sqrt(L) / sqrt(K)) = sqrt(K / L) sum_window r_j

It is proportional to the line's power, so to the beam gain, as a carrier's SNR
is: the tracker peaks on it unchanged.  The window is fixed in LSRK velocity;
the channels' topocentric frequencies are moved to LSRK with the correction
towards where the dish points (shared/physics/lsrk.py), the same code the simulator
puts the line in with.  A dwell with no pointing keeps the topocentric axis
(SPECSYS TOPOCENT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.physics import coords, hi_line
from shared.physics.lsrk import LsrkFrame
from shared.physics.snr import SNR_FLOOR

EDGE_FRACTION = 1.0 / 16.0  # channels at each end of the band left out of the baseline


@dataclass(frozen=True)
class Pointing:
    """Where the dish pointed for a dwell (the measured position, else the commanded one)."""

    x_deg: float
    y_deg: float
    az_deg: float
    el_deg: float
    ra_deg: float
    dec_deg: float
    commanded: tuple[float, float] | None
    measured: tuple[float, float] | None


@dataclass(frozen=True)
class LineSpectrum:
    """One dwell's spectrum and its line; `snr_*`, `carrier_power` (the line's power per sample)
    and `noise_power` (the baseline's) are what the dwell reply carries."""

    t_start: float
    t_end: float
    sample_rate_hz: float
    lo_hz: float
    rest_hz: float
    segments: int
    power: np.ndarray      # averaged, channels in ascending frequency
    baseline: np.ndarray
    line: np.ndarray       # bool: the channels of the line window
    correction_kms: float | None  # LSRK minus topocentric; None: no pointing, topocentric axis
    pointing: Pointing | None
    snr_linear: float
    snr_db: float
    carrier_power: float
    noise_power: float

    @property
    def specsys(self) -> str:
        return "TOPOCENT" if self.correction_kms is None else "LSRK"

    @property
    def channel_hz(self) -> float:
        return self.sample_rate_hz / self.power.size

    @property
    def freq_topo_hz(self) -> np.ndarray:
        m = self.power.size
        return self.lo_hz + (np.arange(m) - m // 2) * self.channel_hz

    @property
    def freq_hz(self) -> np.ndarray:
        """The channels' frequencies in the spectrum's frame (LSRK where the pointing is known)."""
        return hi_line.lsrk_hz(self.freq_topo_hz, self.correction_kms or 0.0)

    @property
    def velocity_kms(self) -> np.ndarray:
        return hi_line.radio_velocity_kms(self.freq_hz, self.rest_hz)

    @property
    def line_to_noise(self) -> np.ndarray:
        return self.power / self.baseline - 1.0


def average_spectrum(iq: np.ndarray, channels: int) -> tuple[np.ndarray, int]:
    """The power spectrum (per sample, ascending frequency, the LO at index channels // 2)
    averaged over the dwell's whole segments, and how many there were."""
    x = np.asarray(iq)
    k = x.size // channels
    if k < 1:
        raise ValueError(f"a dwell of {x.size} IQ samples is shorter than one spectrum of {channels} channels")
    if not np.all(np.isfinite(x)):
        raise ValueError("IQ samples contain NaN or infinity")
    seg = np.fft.fft(x[: k * channels].reshape(k, channels), axis=1)
    power = np.fft.fftshift(np.mean(seg.real ** 2 + seg.imag ** 2, axis=0)) / channels
    return power, k


def line_channels(velocity_kms: np.ndarray, center_kms: float, window_kms: float,
                  order: int) -> tuple[np.ndarray, np.ndarray]:
    """The channels of the line's window, and the line-free ones the baseline is fitted to."""
    m = velocity_kms.size
    line = np.abs(velocity_kms - center_kms) <= 0.5 * window_kms
    edge = max(1, int(m * EDGE_FRACTION))
    free = ~line
    free[:edge] = free[m - edge:] = False
    if not line.any():
        raise ValueError(f"the line window {center_kms - window_kms / 2:g}..{center_kms + window_kms / 2:g} km/s "
                         f"is outside the band ({velocity_kms.min():.0f}..{velocity_kms.max():.0f} km/s): "
                         "tune [receiver] lo_hz to the line")
    if free.sum() < order + 2:
        raise ValueError(f"the line window leaves {int(free.sum())} channels for a baseline of order {order}: "
                         "narrow [receiver] line_window_kms or widen the band")
    return line, free


def fit_baseline(power: np.ndarray, free: np.ndarray, order: int) -> np.ndarray:
    """A polynomial in the channel number through the line-free channels."""
    if not np.all(power[free] > 0):
        raise ValueError("the spectrum has channels with no power: is the receiver delivering samples?")
    xs = np.linspace(-1.0, 1.0, power.size)
    baseline = np.polynomial.polynomial.polyval(xs, np.polynomial.polynomial.polyfit(xs[free], power[free], order))
    if not np.all(baseline > 0):
        raise ValueError("the fitted baseline is not positive across the band")
    return baseline


def line_snr(power: np.ndarray, baseline: np.ndarray, line: np.ndarray, segments: int) -> float:
    """sqrt(K / L) sum over the window of (P / B - 1): the line's power over its radiometer noise."""
    return float(np.sum(power[line] / baseline[line] - 1.0)) * math.sqrt(segments / int(line.sum()))


class LineReceiver:
    """The SDR service's spectral mode: a dwell's samples in, its LSRK spectrum and line SNR out."""

    def __init__(self, receiver, site):
        self.r = receiver
        self.frame = LsrkFrame.of(site)
        self.floor: np.ndarray | None = None
        self.n = 0

    def _floor(self, baseline: np.ndarray) -> np.ndarray:
        """The receiver's noise spectrum averaged over the last `floor_dwells` dwells' baselines (one
        dwell's is off by ~1/sqrt(K x line-free channels), 1.4 % at 64 x 84), as the carrier's
        noise floor is (sdr_svc/estimator.py): a running mean, then an exponential average."""
        if self.floor is None or self.floor.shape != baseline.shape:
            self.floor, self.n = None, 0
        self.n += 1
        w = 1.0 / min(self.n, max(1, self.r.floor_dwells))
        self.floor = baseline if self.floor is None else (1 - w) * self.floor + w * baseline
        return self.floor

    def reset(self) -> None:
        self.floor, self.n = None, 0

    def pointing(self, t: float, req) -> Pointing | None:
        cmd = _pair(getattr(req, "commanded_x_deg", None), getattr(req, "commanded_y_deg", None))
        meas = _pair(getattr(req, "measured_x_deg", None), getattr(req, "measured_y_deg", None))
        xy = meas or cmd
        if xy is None:
            return None
        enu = coords.xy_to_enu(*xy)
        az, el = coords.xy_to_azel(*xy)
        ra, dec = self.frame.radec_deg(t, enu)
        return Pointing(xy[0], xy[1], float(az), float(el), ra, dec, cmd, meas)

    def __call__(self, iq: np.ndarray, t_start: float, t_end: float, sample_rate_hz: float, req=None) -> LineSpectrum:
        r = self.r
        power, k = average_spectrum(iq, r.channels)
        t_mid = 0.5 * (t_start + t_end)
        where = self.pointing(t_mid, req)
        corr = None if where is None else self.frame.correction_kms(t_mid, coords.xy_to_enu(where.x_deg, where.y_deg))
        m = power.size
        f_topo = r.lo_hz + (np.arange(m) - m // 2) * (sample_rate_hz / m)
        v = hi_line.radio_velocity_kms(hi_line.lsrk_hz(f_topo, corr or 0.0), r.rest_frequency_hz)
        line, free = line_channels(v, r.line_center_kms, r.line_window_kms, r.baseline_order)
        baseline = self._floor(fit_baseline(power, free, r.baseline_order))
        snr = max(line_snr(power, baseline, line, k), SNR_FLOOR)
        return LineSpectrum(t_start, t_end, sample_rate_hz, r.lo_hz, r.rest_frequency_hz, k, power, baseline, line,
                            corr, where, snr, 10.0 * math.log10(snr),
                            carrier_power=float(np.sum(power[line] - baseline[line]) / m),
                            noise_power=float(np.mean(baseline)))


def _pair(x, y) -> tuple[float, float] | None:
    return None if x is None or y is None else (float(x), float(y))
