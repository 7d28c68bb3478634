"""`conscan`: an adaptive conical-scan tracker on top of the ephemeris.

Two things make it keep more signal than `fit` at a comparable error:

* It tracks the *offset* of the target from the ephemeris (program track plus a closed-loop
  correction, as real antennas do), not the target itself.  A pointing-model error or the
  residual of a good ephemeris is nearly constant, so the Kalman filter on the offset
  (fit's ConstantVelocityKF, with fit's NIS-driven process noise) can average over many
  steps; a filter on the target itself has to follow the sky's curved motion and cannot.
  With only a start position ([agent] knowledge = "start") the ephemeris is a fixed point
  and this is fit's filter on the target.
* It chooses the scan radius every step.  Each scan dwell at radius r loses about k r^2 of
  the beam's log gain (k = 4 ln2 / BW^2) but measures the centre with an error that falls
  as 1/r (fit_beam_centre's covariance).  The radius that minimises

      3 r^2 + aim_weight * E|error at the aim|^2(r)

  with the filter's own covariance (predicted to the scan, updated with the fit at r,
  predicted to the aim) is small once the filter is confident, wide while it is not: at
  acquisition, and after an innovation far outside what the filter expected (a jump), which
  inflates the filter's covariance.  The signal alone would ask for aim_weight = 4 (the aim
  error costs all four dwells); 1000 also prices the pointing error itself (MAE), and the
  steps to come, which profit from a good measurement now.  It is the exchange rate between
  the two targets: larger scans wider, with less error and less signal.
* Where the dish slews at its rates (servo timing, a real mount) a wider scan also lengthens the
  lead from the scans to the aim, over which the estimate goes stale.  It learns how long its dish
  takes to move from the times between its scan dwells (move_time.py) and predicts each radius to
  the aim over that radius's own lead.  In the paper's timing every move takes the same time and
  this is nothing.
* It may not scan at all (ScanPlan.n_scans = 0: the step's four dwells on the estimate) when
  the same cost says measuring is not worth the scan loss: `skip_factor` x aim_weight x the
  unmeasured covariance at the aim, against the best radius's cost.  At most `max_skips` steps
  in a row, and the dwells on the estimate watch the level (observe_aims): a drop the filter did
  not expect inflates its covariance, so the next step scans.

Its noise model is the dwells' own: the measuring factor's log noise, and, given the receiver's
samples per dwell, the estimator's 2 / (N SNR) at the dwells' level (ln_variance), a fifth of the
variance on the peak at 12 dB and a third at the half-power circle.  Left out, the filter trusted
its fits too much at a low SNR, read the excess NIS as motion and followed the noise.

Two settings are for a target without an ephemeris (a random walk): its process noise starts at
3e-7 deg^2/s^3, what an Ornstein-Uhlenbeck velocity of sigma 0.01 deg/s and tau 600 s has
(2 sigma^2 / tau; with 1e-8 the filter lagged the walk for its first tens of steps), and a fit
whose centre lies beyond the largest jump (the source nearly out of the beam: after a long
acquisition slew, the walk has moved on) moves the estimate there and starts the filter over
instead of being folded in with a huge variance, which left the estimate behind for good.
"""

from __future__ import annotations

import math

import numpy as np

from agent_svc.policies.base import SCAN_POINTS, ScanPlan, StepInput
from agent_svc.policies.fit import LN_NOISE_SD, FitPolicy, cap_jump, fit_beam_centre
from agent_svc.policies.kalman import ConstantVelocityKF
from agent_svc.policies.move_time import fold_moves, fresh_sums, lead_per_radius
from shared import beam
from shared.snr import estimate_ln_variance


def _ln_levels(dwells) -> list[float]:
    """The ln SNR of the dwells that measured one (a positive, finite SNR)."""
    return [math.log(d.snr_linear) for d in dwells if d.snr_linear > 0 and math.isfinite(d.snr_linear)]


def _mean_ln(dwells) -> float | None:
    """The mean ln SNR of the dwells that measured one (None: none did)."""
    levels = _ln_levels(dwells)
    return float(np.mean(levels)) if levels else None


class ConscanPolicy(FitPolicy):
    name = "conscan"
    needs_ephemeris = True

    def __init__(self, scan_radius_deg: float = 1.0, min_radius_deg: float = 0.3, aim_weight: float = 1000.0,
                 jump_gate: float = 4.0, beamwidth_deg: float = 2.0, ln_noise_sd: float = LN_NOISE_SD,
                 accel_psd_range: tuple[float, float] = (1e-14, 1e-5), nis_memory: float = 0.03, q_drift: float = 1.02,
                 accel_psd: float = 3e-7, known_motion_vel_sd: float = 0.002, known_motion_accel_psd: float = 1e-13,
                 may_skip: bool = True, skip_factor: float = 5.0, max_skips: int = 4, drop_gate: float = 4.0,
                 reacquire: bool = True, samples_per_dwell: int | None = None):
        super().__init__(scan_radius_deg=scan_radius_deg, accel_psd=accel_psd, accel_psd_range=accel_psd_range,
                         ln_noise_sd=ln_noise_sd)
        self.known_motion = (known_motion_vel_sd, known_motion_accel_psd)
        # The receiver's samples per dwell: a dwell's ln SNR is noisier than the measuring factor alone by
        # the estimator's own error, 2 / (N SNR) (shared/snr.py), which matters at a low SNR (None: not
        # counted, the measuring factor alone).
        self.samples_per_dwell = samples_per_dwell
        self.min_radius = min(min_radius_deg, scan_radius_deg)
        self.aim_weight = aim_weight
        self.may_skip = may_skip
        self.skip_factor = skip_factor
        self.max_skips = max_skips
        self.drop_gate = drop_gate
        self.level_memory = 0.05
        self.reacquire = reacquire
        self.reacquire_vel_sd = 0.05  # deg/s: as fast as the targets move
        self.jump_gate = jump_gate
        self.nis_memory = nis_memory
        self.raise_above = self.above_high
        self.q_drift = q_drift
        self.k = beam.log_gain_curvature(beamwidth_deg)
        # (a zero radius measures nothing: the grid starts just above it)
        self.radii = np.linspace(max(self.min_radius, 1e-3), max(self.max_scan_radius_deg, 1e-3), 24)
        self.lead_s = 5.0      # scan middle to aim middle, measured each step
        self.lead_radius = 0.0  # the scan radius of the step it was measured at
        self.eph_t = 0.0       # the ephemeris model: its last sample, and its rate
        self.eph_xy = np.zeros(2)
        self.eph_v = np.zeros(2)
        self.eph_samples = 0

    # --- the ephemeris, and the target as ephemeris + offset ------------------------------
    def _eph(self, t: float) -> np.ndarray:
        return self.eph_xy + self.eph_v * (t - self.eph_t)

    def _fold_ephemeris(self, t: float, xy: tuple[float, float]) -> None:
        """A new ephemeris sample: the model runs on from it, at the rate since the last one.  The
        first sample replaces the start the filter was reset to (which may include the session's
        start offset): the offset takes up the difference, so the estimate stays where it is.  Later
        ones move the estimate with the ephemeris: the target follows it, the offset does not."""
        sample = np.asarray(xy, dtype=float)
        self.kf.predict_to(t)
        if self.eph_samples == 0:
            self.kf.s[:2] -= sample - self._eph(t)
        elif t > self.eph_t:
            self.eph_v = (sample - self.eph_xy) / (t - self.eph_t)
        self.eph_t, self.eph_xy = t, sample
        self.eph_samples += 1

    def _target(self, t: float) -> np.ndarray:
        return self._eph(t) + np.asarray(self.kf.position_at(t))

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        # The start is the ephemeris' rate from here until the first sample; the offset starts at zero.
        self.eph_t, self.eph_xy, self.eph_v = t, np.array([x_deg, y_deg], dtype=float), np.asarray(velocity, dtype=float)
        self.eph_samples = 0
        # Given the target's rate (an ephemeris), the offset from it starts at rest and smooth (a pointing-model
        # error, an ephemeris residual); given only a start, the offset is the target's whole motion.
        vel_sd, q = self.known_motion if any(velocity) else (0.02, self.accel_psd)
        self.raise_above = self.known_motion_above_high if any(velocity) else self.above_high
        self.kf = ConstantVelocityKF(0.0, 0.0, t, self.initial_sd, vel_sd, q)
        self.above = 0.5
        self.radius = self.max_scan_radius_deg
        self.skips = 0          # steps without a scan, in a row
        self.peak_ln = None     # ln SNR on the beam's peak, as the dwells on the estimate see it
        self.move_sums = fresh_sums(1)  # how long the dish takes to move: learned anew on each track
        self.lead_growth = 0.0          # s per deg of radius the lead grows by (move_time.py; 0 in paper timing)

    # --- the scan: its radius, or none --------------------------------------------------
    def _choose_scan(self, t_scan: float) -> tuple[int, float]:
        """(scan dwells, radius) minimising the expected log-gain loss of this step's scans and
        dwells on the estimate; no scan (SCAN_POINTS more dwells on the estimate) is one option."""
        kf = self.kf
        F_scan, Q_scan = kf._transition(max(t_scan - kf.t, 0.0))
        P = F_scan @ kf.P @ F_scan.T + Q_scan
        F_aim, Q_aim = kf._transition(self.lead_s)
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        best, best_cost = (SCAN_POINTS, self.max_scan_radius_deg), math.inf
        if self.may_skip and self.eph_samples > 0 and self.skips < self.max_skips:
            # Without a scan nothing is measured: the estimate's error grows to the aim, every dwell
            # of the step pays it, and so do the steps after, which start from a worse estimate.
            P_aim = F_aim @ P @ F_aim.T + Q_aim
            best_cost = self.skip_factor * self.aim_weight * (P_aim[0, 0] + P_aim[1, 1])
            best = (0, 0.0)
        # fit_beam_centre's covariance for three dwells on a circle of radius r, per axis, at the level
        # the scan points will have: the beam's peak (as the dwells on the estimate see it) less k r^2.
        for r in self.radii:
            if self.lead_growth:
                # A dish that slews at its rates: a wider scan also lengthens the lead to the aim.
                F_aim, Q_aim = kf._transition(max(self.lead_s + self.lead_growth * (r - self.lead_radius), 0.0))
            level = None if self.peak_ln is None else self.peak_ln - self.k * r * r
            R = np.eye(2) * self.ln_variance(level) / (4 * self.k**2 * 1.5) / r**2
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            P_aim = F_aim @ ((np.eye(4) - K @ H) @ P) @ F_aim.T + Q_aim
            cost = 3 * r**2 + self.aim_weight * (P_aim[0, 0] + P_aim[1, 1])
            if cost < best_cost:
                best, best_cost = (SCAN_POINTS, float(r)), cost
        return best

    def scan_plan(self, t_scan):
        n, self.radius = self._choose_scan(t_scan)
        self.skips = 0 if n else self.skips + 1
        x, y = self._target(t_scan)
        return ScanPlan(float(x), float(y), self.radius, n_scans=n)

    # --- the step -------------------------------------------------------------------------
    def aim(self, step: StepInput):
        kf = self.kf
        if step.scans:
            # The last step's dwells on the estimate are the fit's reference level (near the peak).
            previous = list(step.previous_aims) or ([step.previous_aim] if step.previous_aim else [])
            dwells = list(step.scans) + previous
            t_ref = float(np.mean([d.t for d in step.scans]))
            x0, y0 = self._target(t_ref)
            velocity = tuple(self.eph_v + kf.s[2:])
            fit = fit_beam_centre(dwells, x0, y0, t_ref, velocity, step.beamwidth_deg,
                                  math.sqrt(self.ln_variance(_mean_ln(step.scans))))
            if fit is not None and self._far(fit[0], x0, y0):
                # The beam's centre lies beyond the scan (the source is out of the beam, or nearly):
                # the fit's direction is sure, its distance is not.  Go there, as far as a step may,
                # and start over from there: wide scans, the velocity free to be learned again.
                z, _ = cap_jump(*fit, x0, y0, self.max_jump)
                kf.predict_to(t_ref)
                kf.s[:2] = z - self._eph(t_ref)
                kf.P[:2, :2] = np.eye(2) * self.max_jump**2
                kf.P[:2, 2:] = kf.P[2:, :2] = 0.0  # (a position set anew: nothing known of it from before)
                kf.P[2:, 2:] += np.eye(2) * self.reacquire_vel_sd**2
                kf.q = max(kf.q, self.accel_psd)
            elif fit is not None:
                z, R = cap_jump(*fit, x0, y0, self.max_jump)
                kf.predict_to(t_ref)
                innovation = z - self._target(t_ref)
                d = kf.update(z - self._eph(t_ref), R, t_ref)
                self._adapt(d * d)
                if d > self.jump_gate:
                    # Far outside what the filter expected: the target jumped or manoeuvred.  Own up to it
                    # in the covariance, so the next scans widen until the filter is sure again.
                    kf.P[:2, :2] += np.outer(innovation, innovation) + np.eye(2) * float(innovation @ innovation)
            self.lead_s = max(step.t_aim - t_ref, 0.0)
            self._learn_move_time(step)
        if step.ephemeris_xy is not None:
            self._fold_ephemeris(step.t_aim, step.ephemeris_xy)
        x, y = self._target(step.t_aim)
        return float(x), float(y)

    def _learn_move_time(self, step: StepInput) -> None:
        """This scan step's moves between its scan points folded into the move-time fit, and what it
        says of the lead per degree of radius."""
        xy = np.array([[(d.x_deg, d.y_deg) for d in step.scans]], dtype=float)
        t = np.array([[d.t for d in step.scans]], dtype=float)
        self.move_sums = fold_moves(self.move_sums, xy, t, np.ones(t.shape, dtype=bool))
        if len(step.scans) == SCAN_POINTS:
            self.lead_growth = float(lead_per_radius(self.move_sums, xy, np.array([self.radius]))[0])
            self.lead_radius = self.radius

    def observe_aims(self, aims) -> None:
        """The step's dwells on the estimate measure the beam's peak less k e^2 for an error e: a level
        well below the peak's (a source that wandered off while the scans were skipped) is an error the
        filter did not expect, so its covariance takes it up and the next step scans, wide."""
        levels = _ln_levels(aims)
        if not levels:
            return
        level = float(np.mean(levels))
        if self.peak_ln is None:
            self.peak_ln = level
            return
        drop = self.peak_ln - level
        if drop > self.drop_gate * math.sqrt(self.ln_variance(level) / len(levels)):
            self.kf.P[:2, :2] += np.eye(2) * (drop / self.k)
            self.skips = self.max_skips  # and no skipping until a scan has measured it
        else:
            # A slow mean of the levels, which an alarm does not move: the level on the estimate drifts
            # with the sky (gain, flux) and rises as the filter converges; the noise averages out.
            self.peak_ln += self.level_memory * (level - self.peak_ln)

    def ln_variance(self, ln_level: float | None) -> float:
        """The variance of a dwell's ln SNR at a level (ln of the linear SNR; None: not known yet): the
        measuring factor's, and the estimator's at that level where the samples per dwell are known."""
        var = self.ln_noise_sd**2
        if self.samples_per_dwell and ln_level is not None and math.isfinite(ln_level):
            var += float(estimate_ln_variance(math.exp(ln_level), self.samples_per_dwell))
        return var

    def _far(self, z: np.ndarray, x0: float, y0: float) -> bool:
        return self.reacquire and math.hypot(*(z - (x0, y0))) > self.max_jump

    def aim_at(self, t: float) -> tuple[float, float]:
        """The estimate at t: the step's dwells that were not scans follow it."""
        x, y = self._target(t)
        return float(x), float(y)

    NIS_MEDIAN = 2 * math.log(2)  # of chi-squared with two degrees of freedom
    above_high, above_low = 0.6, 0.4
    known_motion_above_high = 0.65  # an offset from an ephemeris needs stronger evidence that it moves

    def _adapt(self, nis: float) -> None:
        """fit's process-noise adaptation made robust: it follows how often the NIS exceeds its
        median (half the time, for a consistent filter), not its mean, over a long memory.  The
        measured NIS has heavier tails than chi-squared (a few percent of steps far out); averaged,
        they keep raising the process noise of a filter that should average over hundreds of steps.
        Real manoeuvres show as a majority of steps above the median, and jumps trip the gate."""
        self.above = (1 - self.nis_memory) * self.above + self.nis_memory * float(nis > self.NIS_MEDIAN)
        if self.above > self.raise_above:
            self.kf.q = min(self.kf.q * self.q_step, self.q_range[1])
        else:
            # The NIS hardly tells a smooth offset from a smoother one, so without evidence of motion
            # the process noise drifts down: the filter averages as long as the data allow.
            step = self.q_step if self.above < self.above_low else self.q_drift
            self.kf.q = max(self.kf.q / step, self.q_range[0])

    def estimate(self):
        if self.kf is None:
            return (0.0, 0.0)
        x, y = self._target(self.kf.t)
        return float(x), float(y)
