"""Interference and receiver drift in a dwell's IQ, as a dish meets them ([sim.rfi]).

    x = sqrt(G(t)) (sqrt(S(t)) beacon + noise + bursts + carrier + step noise)

- G(t), the receiver's gain (an LNB warming up, a temperature cycle): a ramp in dB per hour and
  a sinusoid in dB.  It scales the noise as much as the beacon: the SNR of one dwell does not see
  it, a noise floor averaged over earlier dwells does, and a tracker sees the peak level move.
- S(t), the beacon's scintillation: a log-normal intensity of index m (sd over mean) whose log
  follows an Ornstein-Uhlenbeck process of correlation time scint_time_s.
- bursts: complex Gaussian pulses of pulse_width_us every pulse_period_us (a radar's pulses, broad
  in the channel) in pulse_dwell_fraction of the dwells (a sweeping radar's beam).
- carrier: a tone carrier_offset_hz from the beacon (wrapped into the band), drifting at
  carrier_drift_hz_s from the scenario's start, on in carrier_duty of the dwells.
- step noise: extra broadband noise of step_inr_db, on for step_duty of each step_period_s.

Every impairment draws from its own generator (`seed`, its index), so each is reproducible alone and
none moves the world's own draws.  `apply` also returns what it added where (`RfiTruth`): the
flagger's precision and recall are measured against it (bench --rfi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.config import SimRfiConfig

IMPAIRMENTS = ("pulses", "carrier", "step", "gain", "scintillation")
STRONG_SIGMAS = 3.0  # an element is interference "above 3 sigma" when its RFI power is 3x the noise's there


def enabled(cfg: SimRfiConfig) -> tuple[str, ...]:
    """The impairments a configuration turns on."""
    on = {"pulses": cfg.pulse_width_us > 0 and cfg.pulse_dwell_fraction > 0, "carrier": cfg.carrier_duty > 0,
          "step": cfg.step_duty > 0, "gain": cfg.gain_ramp_db_per_h != 0 or cfg.gain_cycle_db > 0,
          "scintillation": cfg.scint_index > 0}
    return tuple(k for k in IMPAIRMENTS if on[k])


@dataclass(frozen=True)
class RfiTruth:
    """Where one dwell's interference is: its power per sample (bursts, step noise: expected) and per
    spectral bin (the carrier's own spectrum), over the receiver noise's power there."""

    sample_inr: np.ndarray
    bin_inr: np.ndarray

    def strong_samples(self) -> np.ndarray:
        return self.sample_inr >= STRONG_SIGMAS

    def strong_bins(self) -> np.ndarray:
        return self.bin_inr >= STRONG_SIGMAS


class Impairments:
    """One session's impairments: stateful (the scintillation's process), driven in dwell order."""

    def __init__(self, cfg: SimRfiConfig, sample_rate_hz: float, t_origin: float):
        self.cfg = cfg
        self.fs = float(sample_rate_hz)
        self.t_origin = float(t_origin)
        self.on = enabled(cfg)
        self.rng = {name: np.random.default_rng([cfg.seed, i]) for i, name in enumerate(IMPAIRMENTS)}
        self.step_phase = float(self.rng["step"].uniform(0.0, 1.0))
        self._scint_log: float | None = None
        self._scint_t = 0.0

    @property
    def any(self) -> bool:
        return bool(self.on)

    def gain(self, t: float) -> float:
        """G(t), linear power."""
        if "gain" not in self.on:
            return 1.0
        c = self.cfg
        h = (t - self.t_origin) / 3600.0
        db = c.gain_ramp_db_per_h * h + c.gain_cycle_db * math.sin(2 * math.pi * (t - self.t_origin) / c.gain_cycle_period_s)
        return 10.0 ** (db / 10.0)

    def scintillation(self, t: float) -> float:
        """S(t), linear power with mean 1 (the log-normal's mean taken out)."""
        if "scintillation" not in self.on:
            return 1.0
        c = self.cfg
        s = math.sqrt(math.log1p(c.scint_index ** 2))  # sd of ln S for index m
        rng = self.rng["scintillation"]
        if self._scint_log is None:
            self._scint_log = float(rng.normal(0.0, s))
        else:
            rho = math.exp(-max(t - self._scint_t, 0.0) / c.scint_time_s)
            self._scint_log = rho * self._scint_log + math.sqrt(1 - rho * rho) * float(rng.normal(0.0, s))
        self._scint_t = t
        return math.exp(self._scint_log - 0.5 * s * s)

    def step_on(self, t: float) -> bool:
        c = self.cfg
        return "step" in self.on and ((t - self.t_origin) / c.step_period_s + self.step_phase) % 1.0 < c.step_duty

    def apply(self, beacon: np.ndarray, noise: np.ndarray, beacon_bin: int, t0: float,
              t1: float) -> tuple[np.ndarray, RfiTruth]:
        """The dwell's samples from its beacon (at FFT bin beacon_bin) and its unit-power receiver
        noise (both n samples, integrated over t0..t1), and where its interference is."""
        n = beacon.size
        c = self.cfg
        t_mid = 0.5 * (t0 + t1)
        x = beacon * math.sqrt(self.scintillation(t_mid)) + noise
        sample_inr = np.zeros(n)
        bin_inr = np.zeros(n)
        if "pulses" in self.on:
            rng = self.rng["pulses"]
            lit = rng.uniform() < c.pulse_dwell_fraction
            width = max(1, int(round(c.pulse_width_us * 1e-6 * self.fs)))
            period = max(width, int(round(c.pulse_period_us * 1e-6 * self.fs)))
            start = int(rng.integers(0, period))
            draw = rng.standard_normal((2, n))  # drawn whether lit or not: the next dwell's draws stay put
            if lit:
                on = np.zeros(n, dtype=bool)
                for s0 in range(start, n, period):
                    on[s0:s0 + width] = True
                inr = 10.0 ** (c.pulse_inr_db / 10.0)
                x = x + np.where(on, (draw[0] + 1j * draw[1]) * math.sqrt(0.5 * inr), 0.0)
                sample_inr[on] += inr
        if "carrier" in self.on:
            rng = self.rng["carrier"]
            lit = rng.uniform() < c.carrier_duty
            phase = float(rng.uniform(0.0, 2 * math.pi))
            if lit:
                # its offset is from the beacon's frequency, wrapped into the band
                f = beacon_bin / n * self.fs + c.carrier_offset_hz + c.carrier_drift_hz_s * (t_mid - self.t_origin)
                f = (f + 0.5 * self.fs) % self.fs - 0.5 * self.fs
                tone = math.sqrt(10.0 ** (c.carrier_inr_db / 10.0)) * np.exp(
                    1j * (2 * math.pi * f / self.fs * np.arange(n) + phase))
                x = x + tone
                bin_inr += np.abs(np.fft.fft(tone)) ** 2 / n
        if self.step_on(t_mid):
            rng = self.rng["step"]
            inr = 10.0 ** (c.step_inr_db / 10.0)
            x = x + (rng.standard_normal(n) + 1j * rng.standard_normal(n)) * math.sqrt(0.5 * inr)
            sample_inr += inr
        return (x * math.sqrt(self.gain(t_mid))).astype(np.complex64), RfiTruth(sample_inr, bin_inr)
