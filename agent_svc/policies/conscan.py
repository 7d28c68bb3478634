"""`conscan`: an adaptive conical-scan tracker on top of the ephemeris.

Two things make it keep more signal than `fit` at a comparable error:

* It tracks the *offset* of the target from the ephemeris (program track plus a closed-loop
  correction, as real antennas do), not the target itself.  A pointing-model error or the
  residual of a good ephemeris is nearly constant, so the Kalman filter on the offset
  (kalman.py's constant-velocity filter, with a NIS-driven process noise) can average over many
  steps; a filter on the target itself has to follow the sky's curved motion and cannot.
  With only a start position ([agent] knowledge = "start") the ephemeris is a fixed point
  and this is fit's filter on the target.
* It chooses the scan radius every step.  Each scan dwell at radius r loses about k r^2 of
  the beam's log gain (k = 4 ln2 / BW^2) but measures the centre with an error that falls
  as 1/r (fit_beam_centres' covariance).  The radius that minimises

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

* It doubts a dwell ([agent] doubt, docs/ARCHITECTURE.md "Interference"): one whose RFI quality is
  low reaches it as a NaN SNR (base.step_arrays) and is left out; and, on an ephemeris' offset, a
  dwell far brighter than the beam allows where it was (burst_gate sd: the source cannot be
  brighter than its peak) is left out of the step's fit, one a step at most.  The level on the
  estimate may follow a trend (level_trend, off: see its comment).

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

The tracker exists once, for n dishes along a leading axis (ConscanBatch), with no per-dish
Python loop in the step path: the training environment's `scheduled` mode runs n of them, and
the live `conscan` (and `rl`, which schedules its scans) is the n = 1 view.  Where a dish skips
(no scan this step, dwells with non-positive or non-finite SNR left out, fewer than three rows,
an ill-conditioned or non-finite fit, no usable level) a mask leaves it as it was; a dish's
ephemeris row that is not finite means "no ephemeris this step", so dishes with and without one
share a batch.  Positions are mount X/Y (deg), times seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping

import numpy as np

from agent_svc.policies.base import SCAN_POINTS, OneTracker, ScanPlan, StepInput, step_arrays
from agent_svc.policies.fit import LN_NOISE_SD, cap_jumps, fit_beam_centres, ln_noise_sd, offsets_at
from agent_svc.policies.kalman import ConstantVelocityFilters, initial_covariance, kf_transition, sandwich
from agent_svc.policies.move_time import fold_moves, fresh_sums, lead_per_radius
from shared.codec import ScheduleCodec, codec_from_env
from shared.physics import beam
from shared.physics.snr import estimate_ln_variance

NIS_MEDIAN = 2 * math.log(2)  # of chi-squared with two degrees of freedom
RADII = 24                    # the scan radius grid's size


@dataclass(frozen=True)
class ConscanSettings:
    scan_radius_deg: float = 1.0              # the widest scan (acquisition)
    min_radius_deg: float = 0.3
    aim_weight: float = 1000.0                # the exchange rate of aim error (deg^2) for scan loss
    jump_gate: float = 4.0                    # a Mahalanobis distance past this: the target jumped
    beamwidth_deg: float = 2.0
    ln_noise_sd: float = LN_NOISE_SD          # the measuring factor's
    samples_per_dwell: int | None = None      # the receiver's: its estimator's noise (None: not counted)
    accel_psd: float = 3e-7                   # a random walk's process noise, deg^2/s^3
    accel_psd_range: tuple[float, float] = (1e-14, 1e-5)
    initial_sd_deg: float = 0.5
    initial_vel_sd: float = 0.02              # deg/s, a target without an ephemeris
    known_motion_vel_sd: float = 0.002        # an offset from an ephemeris: at rest and smooth
    known_motion_accel_psd: float = 1e-13
    nis_memory: float = 0.03
    q_step: float = 1.15
    q_drift: float = 1.02
    above_high: float = 0.6                   # how often the NIS may exceed its median before q rises
    above_low: float = 0.4
    known_motion_above_high: float = 0.65     # an offset from an ephemeris needs stronger evidence that it moves
    max_jump_deg: float = 1.0
    reacquire: bool = True
    reacquire_vel_sd: float = 0.05            # deg/s: as fast as the targets move
    may_skip: bool = True
    skip_factor: float = 5.0
    max_skips: int = 4
    drop_gate: float = 4.0
    level_memory: float = 0.05
    # The level's trend, per step (an alpha-beta filter's beta; 0: none): a receiver whose gain drifts
    # moves the peak level steadily, and a level that lagged it reads as a pointing error.  Off: with
    # 0.01 (and level_memory 0.1) gain-drift's MAE fell from 0.0178 to 0.0113 deg, but on random-fast
    # the trend took a target walking out of the beam for a fading gain and lost it in 3 seeds of 10
    # (MAE 0.050 -> 0.102).  The level should come from the scans' fitted peak instead (issue 27).
    level_trend: float = 0.0
    # A dwell this many sd above the level the filter predicts where it was (the source cannot be brighter
    # than its peak) is interference the receiver's flags missed: left out of the step's fit, at most one a
    # step (0: never).  Only on an ephemeris' offset: a target without one may have walked towards the dwell.
    burst_gate: float = 6.0

    @property
    def min_radius(self) -> float:
        return min(self.min_radius_deg, self.scan_radius_deg)

    @property
    def k(self) -> float:
        return beam.log_gain_curvature(self.beamwidth_deg)

    @cached_property
    def radii(self) -> np.ndarray:
        # (a zero radius measures nothing: the grid starts just above it)
        return np.linspace(max(self.min_radius, 1e-3), max(self.scan_radius_deg, 1e-3), RADII)

    def ln_variance(self, ln_level: np.ndarray) -> np.ndarray:
        """The variance of a dwell's ln SNR at levels (ln of the linear SNR, any shape; NaN: not known
        yet): the measuring factor's, and the estimator's at that level where the samples per dwell
        are known."""
        var = np.full(np.shape(ln_level), self.ln_noise_sd ** 2)
        if not self.samples_per_dwell:
            return var
        known = np.isfinite(ln_level)
        with np.errstate(over="ignore", invalid="ignore"):
            extra = estimate_ln_variance(np.exp(np.where(known, ln_level, 0.0)), self.samples_per_dwell)
        return var + np.where(known, extra, 0.0)


# The tracker that takes every dwell at its word ([agent] doubt = false): no burst gate.  The receiver's RFI
# quality is dropped by the session then, not here.
DOUBTLESS = {"burst_gate": 0.0}


def conscan_settings(env: Mapping[str, Any]) -> ConscanSettings:
    """The conscan tracker's settings for an env config: its widest scan and its beam, and the noise
    its model assumes, the measuring accuracy and, where the codec counts it, the receiver's samples
    per dwell (as make_policy sets up `conscan` for a scenario)."""
    sim = env.get("sim", {}) or {}
    receiver = env.get("receiver", {}) or {}
    counted = codec_from_env(env, ScheduleCodec.mode).receiver_noise
    return ConscanSettings(scan_radius_deg=float(env.get("max_radius_deg", 1.0)),
                           beamwidth_deg=float(sim.get("beamwidth_deg", 2.0)),
                           ln_noise_sd=ln_noise_sd(float(sim.get("snr_acc", 0.95))),
                           samples_per_dwell=int(receiver.get("samples_per_dwell", 2048)) if counted else None)


def _mean_ln(snr: np.ndarray, real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean ln SNR (n,) of each row's real dwells that measured one (a positive, finite SNR; NaN
    where none did), and how many did (n,)."""
    usable = real & (snr > 0) & np.isfinite(snr)
    return _masked_mean(np.log(np.where(usable, snr, 1.0)), usable)


def _masked_mean(values: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over the last axis of the used entries (NaN where none) and how many there were."""
    count = used.sum(axis=-1)
    total = np.where(used, values, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan), count


class ConscanBatch:
    """n conscan trackers stepping together."""

    def __init__(self, n: int, settings: ConscanSettings = ConscanSettings()):
        self.n = n
        self.settings = settings
        self.kf = ConstantVelocityFilters(n)  # on the offset from the ephemeris
        self.lead_s = np.full(n, 5.0)   # scan middle to aim middle, measured each step (a reset keeps it)
        self.lead_radius = np.zeros(n)  # the scan radius of the step it was measured at
        self.reset(np.zeros((n, 2)), np.zeros(n))
        # What the last calls did, per tracker (for tests and for features of a learned policy).
        self.fitted = np.zeros(n, dtype=bool)
        self.reacquired = np.zeros(n, dtype=bool)
        self.jumped = np.zeros(n, dtype=bool)
        self.alarmed = np.zeros(n, dtype=bool)
        self.bursts = np.zeros(n, dtype=bool)

    # --- the state ------------------------------------------------------------------------
    def reset(self, xy: np.ndarray, t: np.ndarray, velocity: np.ndarray | None = None,
              which: np.ndarray | None = None) -> None:
        """Start trackers from X/Y (n, 2) at times t (n,), the ephemeris' rate velocity (n, 2) deg/s
        (none: zero, a start without an ephemeris); only those in `which` (n,) bool, if given.  The
        start is the ephemeris' rate until its first sample; the offset starts at zero.  Given the
        target's rate, the offset from it starts at rest and smooth (a pointing-model error, an
        ephemeris residual); given only a start, the offset is the target's whole motion."""
        n, st = self.n, self.settings
        sel = np.ones(n, dtype=bool) if which is None else np.asarray(which, dtype=bool).reshape(n)
        xy = np.asarray(xy, dtype=float).reshape(n, 2)
        t = np.asarray(t, dtype=float).reshape(n)
        v = np.zeros((n, 2)) if velocity is None else np.asarray(velocity, dtype=float).reshape(n, 2)
        known = (v != 0).any(axis=1)             # NaN counts as given
        P0 = np.where(known[:, None, None], initial_covariance(st.initial_sd_deg, st.known_motion_vel_sd),
                      initial_covariance(st.initial_sd_deg, st.initial_vel_sd))
        self.kf.reset(np.zeros((n, 4)), P0, t, np.where(known, st.known_motion_accel_psd, st.accel_psd), sel)
        fresh = {
            "eph_t": t, "eph_xy": xy, "eph_v": v, "eph_samples": np.zeros(n, dtype=int),
            "raise_above": np.where(known, st.known_motion_above_high, st.above_high),
            "above": np.full(n, 0.5), "radius": np.full(n, st.scan_radius_deg), "skips": np.zeros(n, dtype=int),
            "peak_ln": np.full(n, np.nan),       # ln SNR on the beam's peak as the dwells on the estimate see it (NaN: not yet)
            "peak_rate": np.zeros(n),            # and its trend, ln per step (a drifting receiver gain)
            "aim_ln": np.full(n, np.nan),
            "known_rate": known,                 # started with the target's rate (an ephemeris that moves)
            "move_sums": fresh_sums(n),          # how long the dish takes to move: learned anew on each track
            "lead_growth": np.zeros(n),          # s per deg of radius the lead grows by (0 in paper timing)
        }
        for name, value in fresh.items():
            if which is None:
                setattr(self, name, np.array(value, copy=True))
            else:
                getattr(self, name)[sel] = value[sel]

    # --- the ephemeris, and the target as ephemeris + offset ------------------------------
    def _eph(self, t: np.ndarray) -> np.ndarray:
        return self.eph_xy + self.eph_v * (t - self.eph_t)[:, None]

    def _target(self, t: np.ndarray) -> np.ndarray:
        return self._eph(t) + self.kf.position_at(t)

    def _fold_ephemeris(self, t: np.ndarray, sample: np.ndarray, given: np.ndarray) -> None:
        """A new ephemeris sample where given: the model runs on from it, at the rate since the last
        one.  The first sample replaces the start the filter was reset to (which may include the
        session's start offset): the offset takes up the difference, so the estimate stays where it
        is.  Later ones move the estimate with the ephemeris: the target follows it, the offset does
        not.  A sample at or before the last (a clock stepping back) keeps the rate."""
        kf = self.kf
        kf.predict_to(t, given)
        first = given & (self.eph_samples == 0)
        kf.s[:, :2] = np.where(first[:, None], kf.s[:, :2] - (sample - self._eph(t)), kf.s[:, :2])
        later = given & ~first & (t > self.eph_t)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = (sample - self.eph_xy) / (t - self.eph_t)[:, None]
        self.eph_v = np.where(later[:, None], rate, self.eph_v)
        self.eph_t = np.where(given, t, self.eph_t)
        self.eph_xy = np.where(given[:, None], sample, self.eph_xy)
        self.eph_samples = self.eph_samples + given

    # --- the scan: its radius, or none --------------------------------------------------
    def scan_costs(self, t_scan: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The comparison of the scan options for every tracker, before it is made: the best radius
        of the grid (n,), its cost (n,), the no-scan option's cost (n,; what it would be where
        skipping is not allowed), whether skipping is allowed (n,), and the position variance at the
        aim without a measurement (n,: the trace of its X/Y block, deg^2)."""
        st, kf = self.settings, self.kf
        F_scan, Q_scan = kf_transition(np.maximum(t_scan - kf.t, 0.0), kf.q)
        P = sandwich(F_scan, kf.P) + Q_scan                                      # (n, 4, 4)

        def trace(i: int, j: int) -> np.ndarray:  # of the 2x2 block of P at (i, j), as a column
            return (P[:, i, j] + P[:, i + 1, j + 1])[:, None]

        def unmeasured_at(lead: np.ndarray) -> np.ndarray:
            """The aim's position variance with no measurement, over leads (n, k): tr(G P G^T) + the
            positions' tr(Q_aim), with G = [I, lead I] the aim's rows of F_aim."""
            return trace(0, 0) + 2 * lead * trace(0, 2) + lead ** 2 * trace(2, 2) + 2 * kf.q[:, None] * lead ** 3 / 3

        # Without a scan nothing is measured: the estimate's error grows to the aim, every dwell of the
        # step pays it, and so do the steps after, which start from a worse estimate.
        may_skip = st.may_skip & (self.eph_samples > 0) & (self.skips < st.max_skips)
        unmeasured = unmeasured_at(self.lead_s[:, None])[:, 0]
        skip_cost = st.skip_factor * st.aim_weight * unmeasured
        # The radius grid, as (n, radii, ...): the fit's covariance for three dwells at r, at the level
        # the scan points will have (the peak as the dwells on the estimate see it, less k r^2).
        r, k = st.radii, st.k
        var = st.ln_variance(self.peak_ln[:, None] - k * r ** 2)               # (n, radii)
        rho = var / (4 * k ** 2 * 1.5) / r ** 2                                 # R = rho I, (n, radii)
        # The lead to the aim at each radius: the measured one, longer for a wider scan where the dish
        # slews at its rates (lead_growth; 0 in paper timing).
        lead = np.maximum(self.lead_s[:, None] + self.lead_growth[:, None] * (r - self.lead_radius[:, None]), 0.0)
        # The update's trace at the aim in closed form, for every radius at once.  With G = [I, lead I]
        # the aim's position rows of F_aim: tr(G P+ G^T) = tr(G P G^T) - tr(S^-1 B^T B), B = G P[:, :2]
        # = A + lead C, S = A + rho I, A = P_xy, C = P_vx, the 2x2 inverse written out.
        A, C = P[:, None, :2, :2], P[:, None, 2:, :2]
        B = A + lead[..., None, None] * C                                       # (n, radii, 2, 2)
        M = np.swapaxes(B, -1, -2) @ B
        unmeasured_r = unmeasured_at(lead)                                      # (n, radii)
        a, d = P[:, 0, 0][:, None] + rho, P[:, 1, 1][:, None] + rho
        b = (0.5 * (P[:, 0, 1] + P[:, 1, 0]))[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            gained = (d * M[..., 0, 0] + a * M[..., 1, 1] - b * (M[..., 0, 1] + M[..., 1, 0])) / (a * d - b * b)
        # Each scan dwell at radius r loses about k r^2 of the log gain: 3 r^2 in units of k.
        cost = 3 * r ** 2 + st.aim_weight * (unmeasured_r - gained)
        cost = np.where(np.isnan(cost), np.inf, cost)  # a cost that cannot be had is never the best
        i = np.argmin(cost, axis=1)                    # the first (narrowest) of equal costs
        return r[i], cost[np.arange(self.n), i], skip_cost, may_skip, unmeasured

    def _choose_scan(self, t_scan: np.ndarray, radius_scale: np.ndarray | None = None,
                     skip_scale: np.ndarray | None = None, costs: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scan dwells (n,) and radius (n,) for every tracker.  A learned scheduler
        (shared/codec.py ScheduleCodec) may scale the no-scan option's cost (skip_scale, (n,)) and
        the chosen radius (radius_scale, (n,), within the grid's range); without them this is
        conscan's choice exactly.  costs: scan_costs(t_scan) as the caller already has it, from this
        same state (the scheduler's features are made of them)."""
        st = self.settings
        r_best, scan_cost, skip_cost, may_skip, _ = self.scan_costs(t_scan) if costs is None else costs
        if skip_scale is not None:
            skip_cost = skip_cost * np.asarray(skip_scale, dtype=float).reshape(self.n)
        best_cost = np.where(may_skip, skip_cost, np.inf)
        scan = scan_cost < best_cost
        n_scans = np.where(scan | ~may_skip, SCAN_POINTS, 0)
        if radius_scale is not None:
            scaled = r_best * np.asarray(radius_scale, dtype=float).reshape(self.n)
            r_best = np.clip(scaled, st.radii[0], st.radii[-1])
        radius = np.where(scan, r_best, np.where(may_skip, 0.0, st.scan_radius_deg))
        return n_scans, radius

    def scan_plan(self, t_scan: np.ndarray, radius_scale: np.ndarray | None = None,
                  skip_scale: np.ndarray | None = None, costs: tuple | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scans at t_scan (n,): centre X, Y (n,), radius (n,), scan dwells (n,); radius_scale,
        skip_scale and costs as _choose_scan takes them."""
        t_scan = np.asarray(t_scan, dtype=float).reshape(self.n)
        n_scans, self.radius = self._choose_scan(t_scan, radius_scale, skip_scale, costs)
        self.skips = np.where(n_scans > 0, 0, self.skips + 1)
        xy = self._target(t_scan)
        return xy[:, 0], xy[:, 1], self.radius.copy(), n_scans

    # --- the step -------------------------------------------------------------------------
    def aim(self, scan_xy: np.ndarray, scan_snr: np.ndarray, scan_t: np.ndarray, n_scans: np.ndarray,
            t_aim: np.ndarray, beamwidth_deg: float, prev_xy: np.ndarray | None = None,
            prev_snr: np.ndarray | None = None, prev_t: np.ndarray | None = None,
            n_prev: np.ndarray | None = None, ephemeris_xy: np.ndarray | None = None) -> np.ndarray:
        """The aim X/Y (n, 2) at t_aim (n,), from this step's scan dwells (X/Y (n, m, 2), linear SNR
        (n, m), mid-times (n, m), of which the first n_scans (n,) were made: 0 or 3, the rest are
        ignored), the last step's dwells on the estimate (X/Y (n, p, 2), SNR (n, p), times (n, p),
        the first n_prev (n,) of them real: the fit's reference level, near the peak) and the
        ephemeris at t_aim (n, 2; a non-finite row: none)."""
        n, st, kf = self.n, self.settings, self.kf
        xy = np.asarray(scan_xy, dtype=float).reshape(n, -1, 2)
        snr = np.asarray(scan_snr, dtype=float).reshape(n, -1)
        t = np.asarray(scan_t, dtype=float).reshape(n, -1)
        t_aim = np.asarray(t_aim, dtype=float).reshape(n)
        made = np.arange(xy.shape[1]) < np.asarray(n_scans).reshape(n, 1)    # (n, m)
        scanned = made.any(axis=1)
        t_ref, _ = _masked_mean(t, made)
        t_ref = np.where(scanned, t_ref, kf.t)  # (a placeholder where there is no fit)
        scan_ln, _ = _mean_ln(snr, made)        # the level the fit's noise is taken at
        used = made
        if prev_snr is not None:
            pxy = np.asarray(prev_xy, dtype=float).reshape(n, -1, 2)
            psnr = np.asarray(prev_snr, dtype=float).reshape(n, -1)
            pt = np.asarray(prev_t, dtype=float).reshape(n, -1)
            count = np.full(n, psnr.shape[1]) if n_prev is None else np.asarray(n_prev).reshape(n)
            xy, snr, t = (np.concatenate([xy, pxy], axis=1), np.concatenate([snr, psnr], axis=1),
                          np.concatenate([t, pt], axis=1))
            used = np.concatenate([made, np.arange(psnr.shape[1]) < count[:, None]], axis=1)
        c0 = self._target(t_ref)
        velocity = self.eph_v + kf.s[:, 2:]
        used = used & ~self._burst(xy, snr, t, t_ref, used, c0, velocity, beamwidth_deg)
        z, R, ok = fit_beam_centres(xy, np.where(used, snr, np.nan), t, t_ref, c0, velocity, beamwidth_deg,
                                    np.sqrt(st.ln_variance(scan_ln)))
        ok &= scanned
        z, R, jump = cap_jumps(z, R, c0, st.max_jump_deg)
        # The beam's centre beyond the largest jump (the source out of the beam, or nearly): the fit's
        # direction is sure, its distance is not.  Go there, as far as a step may, and start over from
        # there: wide scans, the velocity free to be learned again.
        far = ok & st.reacquire & (jump > st.max_jump_deg)
        kf.predict_to(t_ref, ok)
        s = kf.s.copy()
        s[:, :2] = z - self._eph(t_ref)
        P = kf.P.copy()
        P[:, :2, :2] = np.eye(2) * st.max_jump_deg ** 2
        P[:, :2, 2:] = P[:, 2:, :2] = 0.0      # (a position set anew: nothing known of it from before)
        P[:, 2:, 2:] += np.eye(2) * st.reacquire_vel_sd ** 2
        kf.s = np.where(far[:, None], s, kf.s)
        kf.P = np.where(far[:, None, None], P, kf.P)
        kf.q = np.where(far, np.maximum(kf.q, st.accel_psd), kf.q)
        # The fit folded in, the process noise adapted, and a jump (far outside what the filter
        # expected: the target jumped or manoeuvred) owned up to in the covariance, so the next scans
        # widen until the filter is sure again.
        fold = ok & ~far
        innovation = z - self._target(t_ref)
        d = kf.update(z - self._eph(t_ref), R, fold)
        self._adapt(d * d, fold)
        jumped = fold & (d > st.jump_gate)
        grow = (np.einsum("ni,nj->nij", innovation, innovation)
                + np.eye(2) * np.einsum("ni,ni->n", innovation, innovation)[:, None, None])
        kf.P[:, :2, :2] = np.where(jumped[:, None, None], kf.P[:, :2, :2] + grow, kf.P[:, :2, :2])
        self.lead_s = np.where(scanned, np.maximum(t_aim - t_ref, 0.0), self.lead_s)
        self._learn_move_time(scan_xy, scan_t, n_scans, scanned)
        self.fitted, self.reacquired, self.jumped = ok, far, jumped
        if ephemeris_xy is not None:
            sample = np.asarray(ephemeris_xy, dtype=float).reshape(n, 2)
            given = np.isfinite(sample).all(axis=1)
            self._fold_ephemeris(t_aim, np.where(given[:, None], sample, 0.0), given)
        return self._target(t_aim)

    def _burst(self, xy, snr, t, t_ref, used, c0, velocity, beamwidth_deg) -> np.ndarray:
        """(n, m) bool: in each row, the used dwell (at most one) whose ln SNR is more than burst_gate
        sd above the level the filter predicts at its place: the peak level less k d^2 for its distance
        d from the predicted centre, with the variance of the dwell's noise, the level's, and the
        predicted centre's (2 k d)^2 sigma^2.  Nothing before the level is known."""
        st, kf = self.settings, self.kf
        out = np.zeros(used.shape, dtype=bool)
        if st.burst_gate <= 0 or not used.any():
            return out
        k = beam.log_gain_curvature(beamwidth_deg)
        u, v = offsets_at(xy, t, t_ref, c0, velocity)
        d2 = u * u + v * v
        pos_var = 0.5 * (kf.P[:, 0, 0] + kf.P[:, 1, 1])
        expected = self.peak_ln[:, None] - k * d2
        var = (st.ln_variance(expected) + st.ln_variance(self.peak_ln)[:, None]
               + 4 * k * k * d2 * pos_var[:, None])
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (np.log(np.where(snr > 0, snr, np.nan)) - expected) / np.sqrt(var)
        z = np.where(used & np.isfinite(z), z, -np.inf)
        worst = np.argmax(z, axis=1)
        rows = np.flatnonzero((z[np.arange(self.n), worst] > st.burst_gate) & self.known_rate)
        out[rows, worst[rows]] = True
        self.bursts = out.any(axis=1)
        return out

    def _learn_move_time(self, scan_xy, scan_t, n_scans, scanned) -> None:
        """Where a scan was made: the moves between its scan points folded into the move-time fit,
        and what it says of the lead per degree of radius."""
        n = self.n
        xy = np.asarray(scan_xy, dtype=float).reshape(n, -1, 2)
        t = np.asarray(scan_t, dtype=float).reshape(n, -1)
        counts = np.asarray(n_scans).reshape(n)
        made = (np.arange(xy.shape[1]) < counts[:, None]) & scanned[:, None]
        self.move_sums = fold_moves(self.move_sums, xy, t, made)
        full = scanned & (counts == SCAN_POINTS)
        if full.any():
            growth = lead_per_radius(self.move_sums, xy[:, :SCAN_POINTS], self.radius)
            self.lead_growth = np.where(full, growth, self.lead_growth)
            self.lead_radius = np.where(full, self.radius, self.lead_radius)

    def aim_at(self, t: np.ndarray) -> np.ndarray:
        """The estimates X/Y (n, 2) at t (n,): the step's dwells that were not scans follow them."""
        return self._target(np.asarray(t, dtype=float).reshape(self.n))

    def estimate(self) -> np.ndarray:
        """The current estimates X/Y (n, 2)."""
        return self._target(self.kf.t)

    def observe_aims(self, snr: np.ndarray, n_aims: np.ndarray | None = None) -> None:
        """The step's dwells on the estimate, their linear SNR (n, p), the first n_aims (n,) of each
        row real.  They measure the beam's peak less k e^2 for an error e: a level well below the
        peak's (a source that wandered off while the scans were skipped) is an error the filter did
        not expect, so its covariance takes it up and the next step scans, wide."""
        st = self.settings
        snr = np.asarray(snr, dtype=float).reshape(self.n, -1)
        real = np.ones(snr.shape, dtype=bool) if n_aims is None else \
            np.arange(snr.shape[1]) < np.asarray(n_aims).reshape(self.n, 1)
        level, count = _mean_ln(snr, real)
        seen = count > 0
        first = seen & np.isnan(self.peak_ln)
        later = seen & ~first
        predicted = self.peak_ln + self.peak_rate  # the level where its trend takes it by this step
        drop = predicted - level
        with np.errstate(invalid="ignore", divide="ignore"):
            alarm = later & (drop > st.drop_gate * np.sqrt(st.ln_variance(level) / count))
        grow = np.eye(2) * np.where(alarm, drop / st.k, 0.0)[:, None, None]
        P = self.kf.P
        P[:, :2, :2] = np.where(alarm[:, None, None], P[:, :2, :2] + grow, P[:, :2, :2])
        self.skips = np.where(alarm, st.max_skips, self.skips)  # and no skipping until a scan has measured it
        # Otherwise a slow mean of the levels (and, with level_trend, their trend), which an alarm does not
        # move: the level on the estimate drifts with the sky (gain, flux) and rises as the filter
        # converges; the noise averages out.
        calm = later & ~alarm
        rise = level - predicted
        self.peak_ln = np.where(first, level, np.where(calm, predicted + st.level_memory * rise,
                                                       np.where(later, predicted, self.peak_ln)))
        self.peak_rate = np.where(calm, self.peak_rate + st.level_trend * rise, self.peak_rate)
        self.alarmed = alarm
        self.aim_ln = np.where(seen, level, np.nan)  # the mean ln SNR of these dwells (a learned scheduler's input)

    # --- one tracker on a live step (n = 1) -------------------------------------------------
    def aim_step(self, step: StepInput) -> np.ndarray:
        """aim of one tracker on a live step: the aim X/Y as (1, 2)."""
        prev = list(step.previous_aims) or ([step.previous_aim] if step.previous_aim else [])
        eph = np.full((1, 2), np.nan) if step.ephemeris_xy is None else np.array([step.ephemeris_xy], dtype=float)
        return self.aim(*step_arrays(step.scans), np.array([len(step.scans)]), np.array([step.t_aim]),
                        step.beamwidth_deg, *step_arrays(prev), np.array([len(prev)]), eph)

    def _adapt(self, nis, mask):
        """fit's process-noise adaptation made robust, where a fit was folded in: it follows how often
        the NIS exceeds its median (half the time, for a consistent filter), not its mean, over a long
        memory.  The measured NIS has heavier tails than chi-squared (a few percent of steps far out);
        averaged, they keep raising the process noise of a filter that should average over hundreds
        of steps.  Real manoeuvres show as a majority of steps above the median, and jumps trip the
        gate.  The NIS hardly tells a smooth offset from a smoother one, so without evidence of motion
        the process noise drifts down: the filter averages as long as the data allow."""
        st, kf = self.settings, self.kf
        above = (1 - st.nis_memory) * self.above + st.nis_memory * (nis > NIS_MEDIAN)
        lo, hi = st.accel_psd_range
        step = np.where(above < st.above_low, st.q_step, st.q_drift)
        q = np.where(above > self.raise_above, np.minimum(kf.q * st.q_step, hi), np.maximum(kf.q / step, lo))
        self.above = np.where(mask, above, self.above)
        kf.q = np.where(mask, q, kf.q)


class ConscanPolicy(OneTracker):
    """The live `conscan` policy: ConscanBatch with n = 1."""

    name = "conscan"
    needs_ephemeris = True

    def __init__(self, **settings):
        super().__init__(ConscanBatch(1, ConscanSettings(**settings)))

    def scan_plan(self, t_scan):
        x, y, r, n = self.batch.scan_plan(np.array([t_scan], dtype=float))
        return ScanPlan(float(x[0]), float(y[0]), float(r[0]), n_scans=int(n[0]))

    def aim_at(self, t: float) -> tuple[float, float]:
        """The estimate at t: the step's dwells that were not scans follow it."""
        x, y = self.batch.aim_at(np.array([t], dtype=float))[0]
        return float(x), float(y)

    def observe_aims(self, aims) -> None:
        self.batch.observe_aims(step_arrays(aims)[1])
