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

from shared.fields import QUERY_WINDOW_S, QUERY_WINDOW_YEARS
from shared.physics import beam, coords
from shared.protocol.messages import Truth
from shared.physics.mount_geometry import geometry_of
from shared.physics.interference import Impairments, RfiTruth
from shared.physics.noise import NoiseModel
from shared.physics.pointing_model import PointingModel
from shared.scenario import Scenario
from shared.physics.servo import AxisRates, TimingModel, position_at
from shared.physics.targets import TargetSpecError, make_track
from sim_svc.homing import SIM_AXES, home_axis

# The axes' limit switches, this far beyond the mount's soft limits (the mount service never sends the
# dish past those; the hardware link can be asked anything): an axis driven there stops at the switch.
HARD_MARGIN_DEG = 2.0


def hard_limits(geometry) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest true axis angles the simulated hardware reaches."""
    lo, hi = geometry.axis_limits
    return np.asarray(lo, dtype=float) - HARD_MARGIN_DEG, np.asarray(hi, dtype=float) + HARD_MARGIN_DEG


@dataclass(frozen=True)
class Segment:
    """One motion of the true axes: from `start` at t0 to `end` at t1, then at rest, or moving on at
    `drift` (deg/s an axis: a goto that follows the target).  A reading of the mount's telemetry is a
    segment of no length."""

    t0: float
    t1: float
    start: tuple[float, float]
    end: tuple[float, float]
    rates: AxisRates
    drift: tuple[float, float] | None = None
    limits: tuple[np.ndarray, np.ndarray] | None = None  # a drift stops at the limit switches

    def after(self, t: float) -> np.ndarray:
        """Where the axes are at t >= t1."""
        end = np.asarray(self.end)
        if self.drift is None:
            return end
        here = end + np.asarray(self.drift) * (t - self.t1)
        return here if self.limits is None else np.clip(here, *self.limits)


@dataclass(frozen=True)
class Pose:
    t: float
    axis1_enc_deg: float  # X, or azimuth on an Az/El mount
    axis2_enc_deg: float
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
            self.geometry = geometry_of(scenario.config.mount)
            self.hard = hard_limits(self.geometry)
            # dish = "telemetry": the dish is real (a rotator), so its direction comes from the mount's
            # telemetry, and the sky runs on the wall clock; the sim is only the sky and the receiver.
            self.from_telemetry = self.cfg.dish == "telemetry"
            self.speed = 1.0 if self.from_telemetry else self.cfg.speed if speed is None else float(speed)
            self.t = time.time() if self.from_telemetry else scenario.t_start
            self.true_axes = np.array(scenario.config.mount.stow_axes, dtype=float)
            # The incremental encoders' count at power-up is arbitrary: homing removes this offset.
            self.enc_offset = np.full(2, self.cfg.power_up_offset_deg)
            self.enc_axes = self.noise.encoder_reading(self.true_axes) + self.enc_offset
            self.segments: deque[Segment] = deque(maxlen=256)
            # Where the beam is off the axes: [sim] index offsets and [sim.pointing] (shared/physics/pointing_model.py).
            self.pointing = PointingModel.from_sim(self.cfg, self.geometry.name)
            # [sim.rfi]: interference and receiver drift in the IQ, each from its own generator.
            self.rfi = Impairments(self.cfg.rfi, self.receiver.sample_rate_hz, scenario.t_start)
            self.last_rfi: RfiTruth | None = None  # where the last dwell's interference is (bench --rfi)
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
    def goto(self, axis1_deg: float, axis2_deg: float, rate1: float, rate2: float,
             drift: tuple[float, float] | None = None) -> Pose:
        """Drive the axes to commanded encoder angles; returns the encoder reading on arrival.  With
        `drift` (deg/s an axis) the axes move on at that rate after arriving, until the next motion
        or a stop: a dwell on a moving target."""
        with self._lock:
            self._stop.clear()
            rates = AxisRates(rate1, rate2).limit(self.timing.servo_rates)
            start = self._axes_now()
            asked = self.noise.true_position(np.array([axis1_deg, axis2_deg], dtype=float) - self.enc_offset)
            goal = np.clip(asked, *self.hard)  # beyond a limit switch the axis stops at it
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
                stopped = bool(np.any(goal != asked))
            return self._arrive(t0, start, end, stopped, drift=None if stopped else drift)

    def _drifting(self) -> Segment | None:
        """The last motion, where its axes are moving on at its drift; None where they are at rest."""
        last = self.segments[-1] if self.segments else None
        return last if last is not None and last.drift is not None else None

    def _axes_now(self) -> np.ndarray:
        """The true axes now: where the last motion ended, or where its drift has taken them."""
        last = self._drifting()
        return self.true_axes.copy() if last is None else last.after(self.t)

    def _arrive(self, t0: float, start: np.ndarray, end: np.ndarray, stopped: bool = False,
                drift: tuple[float, float] | None = None) -> Pose:
        """A motion from `start` at t0 has ended at `end` now: record it, read the encoders."""
        # A stop while the motion ran (from another thread) ends the drift before it begins.
        moving_on = drift is not None and any(drift) and not self._stop.is_set()
        drift = (float(drift[0]), float(drift[1])) if moving_on else None
        self.segments.append(Segment(t0, self.t, tuple(start), tuple(end),
                                     AxisRates(*(np.maximum(np.abs(end - start), 1e-12) / max(self.t - t0, 1e-9))),
                                     drift, self.hard))
        self.true_axes = end
        self.enc_axes = self.noise.encoder_reading(end) + self.enc_offset
        self.moves += 1
        return Pose(self.t, float(self.enc_axes[0]), float(self.enc_axes[1]), False, t0, stopped)

    def home(self) -> Pose:
        """The paper's zenith calibration (sim_svc/homing.py) on both axes: the axes end at their
        zero and the encoders' power-up offset is gone."""
        with self._lock:
            self._stop.clear()
            rates = self.timing.servo_rates
            start = self._axes_now()
            runs = [home_axis(float(start[i]), SIM_AXES[i], r) for i, r in enumerate((rates.x_deg_s, rates.y_deg_s))]
            end = np.array([r.final_deg for r in runs])
            t0 = self.t
            self._pass_time(max(r.seconds for r in runs), interruptible=False)
            self.enc_offset = np.zeros(2)  # the incremental counts are reset at the zenith
            return self._arrive(t0, start, end)

    def observe_mount(self, t: float, axis1_deg: float, axis2_deg: float) -> None:
        """dish = "telemetry": where the mount says the real dish is (its encoders, at time t)."""
        with self._lock:
            axes = (float(axis1_deg), float(axis2_deg))
            self.segments.append(Segment(t, t, axes, axes, AxisRates(1.0, 1.0)))
            self.true_axes = self.enc_axes = np.array(axes)

    def sync_clock(self) -> None:
        """dish = "telemetry": the sky runs on the wall clock."""
        if self.from_telemetry:
            self.t = max(self.t, time.time())

    def stop(self) -> None:
        """Cut a paced motion short (takes effect at once, outside the lock), and a drift."""
        self._stop.set()
        if self._lock.acquire(blocking=False):  # no motion running: end the drift where it has got to
            try:
                self._end_drift()
            finally:
                self._lock.release()

    def _end_drift(self) -> None:
        last = self._drifting()
        if last is not None:
            here = last.after(self.t)
            self.enc_axes = self.enc_axes + (here - self.true_axes)
            self.true_axes = here
            self.segments.append(Segment(self.t, self.t, tuple(here), tuple(here), AxisRates(1.0, 1.0)))

    def read(self) -> Pose:
        with self._lock:
            last = self._drifting()
            enc = self.enc_axes if last is None else self.enc_axes + (last.after(self.t) - self.true_axes)
            return Pose(self.t, float(enc[0]), float(enc[1]), False, self.t)

    def true_pose_at(self, t: float) -> np.ndarray:
        for seg in reversed(self.segments):
            if seg.t0 <= t:
                if t >= seg.t1:
                    return seg.after(t)
                return position_at(seg.start, seg.end, seg.rates, t - seg.t0)
        return self.true_axes.copy() if not self.segments else np.asarray(self.segments[0].start)

    # --- receiver hardware -----------------------------------------------------------
    def beam_xy(self, true_axes: np.ndarray):
        """Where the beam points (X/Y) for true axis angles (the pointing-model error sits on the axes)."""
        return self.geometry.to_sky(*self.pointing.beam_axes(*true_axes))

    def gain_at(self, t: float) -> float:
        bx, by = self.beam_xy(self.true_pose_at(t))
        tx, ty = self.target.xy_at(t)
        return beam.gain(coords.separation_deg(bx, by, tx, ty), self.cfg.beamwidth_deg)

    def iq(self, duration_s: float) -> IqBlock:
        """Integrate the receiver for a dwell where the dish points: a carrier whose power follows
        the beam gain times the paper's U(SNR_acc, 1), plus unit-power receiver noise, plus [sim.rfi]'s
        interference and drift (shared/physics/interference.py); in the
        hydrogen line's mode ([receiver] mode = "hi") receiver noise whose spectrum carries the line."""
        with self._lock:
            t0 = self.t
            self._pass_time(self.timing.dwell_duration(duration_s), interruptible=False)
            t1 = self.t
            # The target moves during the dwell: average the gain over its start, middle and end.
            g = float(np.mean([self.gain_at(t) for t in (t0, 0.5 * (t0 + t1), t1)]))
            if self.receiver.mode == "hi":
                self.dwells += 1
                return IqBlock(t0, t1, self.receiver.sample_rate_hz, 0, self._hi_iq(g, 0.5 * (t0 + t1)))
            snr = 10 ** (self.receiver.peak_snr_db / 10) * self.noise.signal_factor() * g
            n = self.receiver.samples_per_dwell
            k = self.receiver.carrier_bin % n
            phase = self.rng.uniform(0, 2 * np.pi)
            carrier = np.sqrt(snr) * np.exp(1j * (2 * np.pi * k * np.arange(n) / n + phase))
            noise = (self.rng.standard_normal(n) + 1j * self.rng.standard_normal(n)) * np.sqrt(0.5)
            self.dwells += 1
            if self.rfi.any:
                iq, self.last_rfi = self.rfi.apply(carrier, noise, k, t0, t1)
                return IqBlock(t0, t1, self.receiver.sample_rate_hz, k, iq)
            return IqBlock(t0, t1, self.receiver.sample_rate_hz, k, (carrier + noise).astype(np.complex64))

    def _hi_iq(self, g: float, t: float) -> np.ndarray:
        """A dwell of receiver noise carrying the target's HI line: FFT bin j of the dwell has power

            1 + (T_peak / T_sys) U(SNR_acc, 1) g B(v_j)

        with B the profile (shared/physics/hi_line.py) at the LSRK velocity that the bin's topocentric
        frequency receives towards the target (shared/physics/lsrk.py: the SDR service undoes the same
        correction).  Complex Gaussian bins of that power, transformed, are the samples."""
        # Imported here, not at the top of this shared file: only the line's mode needs them.
        from shared.physics import hi_line
        from shared.physics.lsrk import LsrkFrame

        r, n, site = self.receiver, self.receiver.samples_per_dwell, self.scenario.config.site
        frame = getattr(self, "_hi_frame", None)
        if frame is None or frame.site != (site.lat_deg, site.lon_deg, site.height_m):
            frame = self._hi_frame = LsrkFrame.of(site)
        corr = frame.correction_kms(t, coords.xy_to_enu(*self.target.xy_at(t)))
        f_topo = r.lo_hz + np.fft.fftfreq(n, 1.0 / r.sample_rate_hz)
        v = hi_line.radio_velocity_kms(hi_line.lsrk_hz(f_topo, corr), r.rest_frequency_hz)
        line = self.cfg.hi_line_to_noise * self.noise.signal_factor() * g
        psd = 1.0 + line * hi_line.PROFILES[self.cfg.hi_profile].brightness(v)
        bins = (self.rng.standard_normal(n) + 1j * self.rng.standard_normal(n)) * np.sqrt(0.5 * psd)
        return (np.fft.ifft(bins) * np.sqrt(n)).astype(np.complex64)

    # --- truth (simulation only) ---------------------------------------------------------
    def truth(self, t: float) -> Truth:
        """What the simulator knows at t: where the target and the beam are.  TargetSpecError for a
        time more than QUERY_WINDOW_S from the sim's clock (a session asks of its own dwells)."""
        if not abs(t - self.t) <= QUERY_WINDOW_S:
            raise TargetSpecError(f"truth at {t!r}: more than {QUERY_WINDOW_YEARS} years from the "
                                  f"sim's clock ({self.t!r})")
        with self._lock:
            bx, by = self.beam_xy(self.true_pose_at(t))
            tx, ty = self.target.xy_at(t)
            err = coords.separation_deg(bx, by, tx, ty)
            return Truth(t=t, target_x_deg=tx, target_y_deg=ty, target_el_deg=float(coords.elevation_of_xy(tx, ty)),
                         beam_x_deg=float(bx), beam_y_deg=float(by), error_deg=float(err),
                         gain=beam.gain(err, self.cfg.beamwidth_deg))

    def state(self) -> dict:
        # No lock: a paced slew holds it, and a status query must not wait for the dish.
        x, y = self.geometry.to_sky(*self.true_axes)
        return {"scenario": self.scenario.name, "seed": self.seed, "t": self.t, "speed": self.speed,
                "geometry": self.geometry.name, "dish": self.cfg.dish,
                "true_axes_deg": [float(a) for a in self.true_axes], "true_x_deg": float(x), "true_y_deg": float(y),
                "moves": self.moves, "dwells": self.dwells}

