"""The simulated physical world: the sim clock, the true dish pose under the servo
model, encoder readout, the target's true position, the beam gain, the noise.

No network here: sim_svc/service.py puts it on the bus as the hardware side of
the mount's and the SDR's `sim` drivers, and the training environment uses the
same shared/ physics.  Deterministic for a scenario and seed: every random
draw comes from one generator, in the order the hardware is asked.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from shared import beam, coords
from shared.messages import Truth
from shared.noise import NoiseModel
from shared.scenario import Scenario
from shared.servo import AxisRates, TimingModel, position_at
from shared.targets import make_track


@dataclass(frozen=True)
class Segment:
    """One motion of the true axes: from `start` at t0 to `end` at t1 (then at rest)."""

    t0: float
    t1: float
    start: tuple[float, float]
    end: tuple[float, float]
    rates: AxisRates


@dataclass(frozen=True)
class Pose:
    t: float
    x_enc_deg: float
    y_enc_deg: float
    moving: bool
    t_start: float = 0.0
    stopped: bool = False


@dataclass(frozen=True)
class IqBlock:
    t_start: float
    t_end: float
    sample_rate_hz: float
    carrier_bin: int
    iq: np.ndarray  # complex64


class World:
    def __init__(self, scenario: Scenario, seed: int | None = None, speed: float | None = None):
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.load(scenario, seed, speed)

    # --- set-up --------------------------------------------------------------------
    def load(self, scenario: Scenario, seed: int | None = None, speed: float | None = None) -> None:
        with self._lock:
            self.scenario = scenario
            self.seed = scenario.seed if seed is None else int(seed)
            self.cfg = scenario.config.sim
            self.receiver = scenario.config.receiver
            self.rng = np.random.default_rng(self.seed)
            self.noise = NoiseModel(self.cfg, self.rng)
            self.timing = TimingModel(self.cfg)
            self.target = make_track(scenario.target, scenario.config.site)
            self.speed = self.cfg.speed if speed is None else float(speed)
            self.t = scenario.t_start
            stow = (scenario.config.mount.stow_x_deg, scenario.config.mount.stow_y_deg)
            self.true_xy = np.array(stow, dtype=float)
            self.enc_xy = self.noise.encoder_reading(self.true_xy)
            self.segments: deque[Segment] = deque(maxlen=256)
            self.pm_offset = np.array([self.cfg.pointing_model_x_deg, self.cfg.pointing_model_y_deg])
            self.dwells = 0
            self.moves = 0

    # --- the clock -----------------------------------------------------------------
    def _pass_time(self, duration: float, interruptible: bool = True) -> float:
        """Advance the sim clock (pacing at `speed` x real time if set); returns the time that passed.

        A stop request ends a paced wait early; unpaced, time jumps at once.
        """
        if duration <= 0:
            return 0.0
        if self.speed <= 0:
            self.t += duration
            return duration
        wall_start = time.monotonic()
        wall_end = wall_start + duration / self.speed
        while not (interruptible and self._stop.is_set()):
            left = wall_end - time.monotonic()
            if left <= 0:
                break
            self._stop.wait(min(left, 0.05))
        passed = min(duration, (time.monotonic() - wall_start) * self.speed)
        self.t += passed
        return passed

    # --- mount hardware --------------------------------------------------------------
    def goto(self, x_deg: float, y_deg: float, rate_x: float, rate_y: float) -> Pose:
        """Drive the axes to a commanded X/Y; returns the encoder reading on arrival."""
        with self._lock:
            self._stop.clear()
            rates = AxisRates(rate_x, rate_y).limit(self.timing.servo_rates)
            start = self.true_xy.copy()
            goal = self.noise.true_position(np.array([x_deg, y_deg], dtype=float))
            duration = self.timing.move_duration(start, goal, rates)
            t0 = self.t
            passed = self._pass_time(duration)
            stopped = passed < duration
            if stopped:
                # The axes stop where the slew had got to; paper timing spreads the slew over the move.
                frac_rates = rates if self.cfg.timing == "servo" else AxisRates(
                    *(np.maximum(np.abs(goal - start), 1e-12) / duration))
                end = position_at(start, goal, frac_rates, passed)
            else:
                end = goal
            self.segments.append(Segment(t0, self.t, tuple(start), tuple(end),
                                         AxisRates(*(np.maximum(np.abs(end - start), 1e-12)
                                                     / max(self.t - t0, 1e-9)))))
            self.true_xy = end
            self.enc_xy = self.noise.encoder_reading(end)
            self.moves += 1
            return Pose(self.t, float(self.enc_xy[0]), float(self.enc_xy[1]), False, t0, stopped)

    def stop(self) -> None:
        """Cut a paced motion short (takes effect at once, outside the lock)."""
        self._stop.set()

    def read(self) -> Pose:
        with self._lock:
            return Pose(self.t, float(self.enc_xy[0]), float(self.enc_xy[1]), False, self.t)

    def true_pose_at(self, t: float) -> np.ndarray:
        for seg in reversed(self.segments):
            if seg.t0 <= t:
                if t >= seg.t1:
                    return np.asarray(seg.end)
                return position_at(seg.start, seg.end, seg.rates, t - seg.t0)
        return self.true_xy.copy() if not self.segments else np.asarray(self.segments[0].start)

    # --- receiver hardware -----------------------------------------------------------
    def beam_xy(self, true_xy: np.ndarray) -> np.ndarray:
        """Where the beam points for true axis angles (the pointing-model error sits here)."""
        return true_xy + self.pm_offset

    def gain_at(self, t: float) -> float:
        bx, by = self.beam_xy(self.true_pose_at(t))
        tx, ty = self.target.xy_at(t)
        return beam.gain(coords.separation_deg(bx, by, tx, ty), self.cfg.beamwidth_deg)

    def iq(self, duration_s: float) -> IqBlock:
        """Integrate the receiver for a dwell where the dish points: a carrier whose power follows
        the beam gain times the paper's U(SNR_acc, 1), plus unit-power receiver noise."""
        with self._lock:
            t0 = self.t
            self._pass_time(self.timing.dwell_duration(duration_s), interruptible=False)
            t1 = self.t
            # The target moves during the dwell: average the gain over its start, middle and end.
            g = float(np.mean([self.gain_at(t) for t in (t0, 0.5 * (t0 + t1), t1)]))
            snr = 10 ** (self.receiver.peak_snr_db / 10) * self.noise.signal_factor() * g
            n = self.receiver.samples_per_dwell
            k = self.receiver.carrier_bin % n
            phase = self.rng.uniform(0, 2 * np.pi)
            carrier = np.sqrt(snr) * np.exp(1j * (2 * np.pi * k * np.arange(n) / n + phase))
            noise = (self.rng.standard_normal(n) + 1j * self.rng.standard_normal(n)) * np.sqrt(0.5)
            self.dwells += 1
            return IqBlock(t0, t1, self.receiver.sample_rate_hz, k, (carrier + noise).astype(np.complex64))

    # --- truth (simulation only) ---------------------------------------------------------
    def truth(self, t: float) -> Truth:
        with self._lock:
            true_xy = self.true_pose_at(t)
            bx, by = self.beam_xy(true_xy)
            tx, ty = self.target.xy_at(t)
            err = coords.separation_deg(bx, by, tx, ty)
            return Truth(t=t, target_x_deg=tx, target_y_deg=ty, target_el_deg=float(coords.elevation_of_xy(tx, ty)),
                         beam_x_deg=float(bx), beam_y_deg=float(by), error_deg=float(err),
                         gain=beam.gain(err, self.cfg.beamwidth_deg))

    def state(self) -> dict:
        # No lock: a paced slew holds it, and a status query must not wait for the dish.
        return {"scenario": self.scenario.name, "seed": self.seed, "t": self.t, "speed": self.speed,
                "true_x_deg": float(self.true_xy[0]), "true_y_deg": float(self.true_xy[1]),
                "moves": self.moves, "dwells": self.dwells}

