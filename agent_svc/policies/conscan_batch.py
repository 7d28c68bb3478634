"""The `conscan` tracker (agent_svc/policies/conscan.py) vectorised over n independent trackers.

What ConscanPolicy does for one tracker, ConscanBatch does for n at once, with the tracker axis
leading every array and no per-tracker Python loop in the step path: the ephemeris model (a
last sample and its rate, the filter on the offset from it), the choice of the scan (the radius
grid's cost against the no-scan option, in closed form over the grid), the fit of the scans plus
the previous step's dwells on the estimate, the cap on a far fit, the reacquire branch, the
Kalman update, the NIS-median adaptation of the process noise, the jump gate, and the level
watch on the dwells on the estimate.  Where the scalar code skips (no scan this step, dwells with
non-positive or non-finite SNR left out, fewer than three rows, an ill-conditioned fit, no usable
level) a mask leaves that tracker as it was.  Same inputs give the same outputs and state as n
ConscanPolicy instances, to float rounding (tests/test_conscan_batch.py).

Two deliberate differences, as in fit_batch: a fit with non-finite positions or times is skipped
here, where the scalar code would carry NaN on; and a tracker's ephemeris row that is not finite
means "no ephemeris this step" (StepInput.ephemeris_xy = None), so trackers with and without one
share a batch.

The settings are a ConscanPolicy's, built from the same keyword arguments, so they are declared
once, in conscan.py (and fit.py under it).  Positions are mount X/Y (deg), times seconds.
"""

from __future__ import annotations

import numpy as np

from agent_svc.policies.base import SCAN_POINTS, StepInput
from agent_svc.policies.conscan import ConscanPolicy
from agent_svc.policies.fit_batch import cap_jumps, fit_beam_centres, kf_transition
from agent_svc.policies.move_time import fold_moves, fresh_sums, lead_per_radius
from shared.snr import estimate_ln_variance


def _sandwich(F: np.ndarray, P: np.ndarray) -> np.ndarray:
    """F P F^T over the leading axes."""
    return F @ P @ np.swapaxes(F, -1, -2)


def _mean_ln(snr: np.ndarray, real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean ln SNR (n,) of each row's real dwells that measured one (a positive, finite SNR; NaN
    where none did), and how many did (n,): conscan.py's _ln_levels, batched."""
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

    def __init__(self, n: int, **conscan_kwargs):
        self.n = n
        st = self.settings = ConscanPolicy(**conscan_kwargs)
        # The initial states ConscanPolicy.reset gives, without and with a known rate (they depend on
        # nothing else but the start).
        st.reset(0.0, 0.0, 0.0)
        self._start = (st.kf.P.copy(), float(st.kf.q), float(st.raise_above))
        st.reset(0.0, 0.0, 0.0, velocity=(1.0, 0.0))
        self._start_known = (st.kf.P.copy(), float(st.kf.q), float(st.raise_above))
        self._above0, self._radius0 = float(st.above), float(st.radius)
        self._H_pad = np.zeros((2, 4))  # K H is K in the first two columns
        self._H_pad[0, 0] = self._H_pad[1, 1] = 1.0
        self.lead_s = np.full(n, float(st.lead_s))   # reset keeps it, as the scalar code does
        self.lead_radius = np.zeros(n)
        self.reset(np.zeros((n, 2)), np.zeros(n))
        # What the last calls did, per tracker (for tests and for features of a learned policy).
        self.fitted = np.zeros(n, dtype=bool)
        self.reacquired = np.zeros(n, dtype=bool)
        self.jumped = np.zeros(n, dtype=bool)
        self.alarmed = np.zeros(n, dtype=bool)

    # --- the state ------------------------------------------------------------------------
    def reset(self, xy: np.ndarray, t: np.ndarray, velocity: np.ndarray | None = None,
              which: np.ndarray | None = None) -> None:
        """Start trackers from X/Y (n, 2) at times t (n,), the ephemeris' rate velocity (n, 2) deg/s
        (none: zero, a start without an ephemeris); only those in `which` (n,) bool, if given."""
        n = self.n
        sel = np.ones(n, dtype=bool) if which is None else np.asarray(which, dtype=bool).reshape(n)
        xy = np.asarray(xy, dtype=float).reshape(n, 2)
        t = np.asarray(t, dtype=float).reshape(n)
        v = np.zeros((n, 2)) if velocity is None else np.asarray(velocity, dtype=float).reshape(n, 2)
        known = (v != 0).any(axis=1)             # `any(velocity)`: NaN counts as given, as there
        P0 = np.where(known[:, None, None], self._start_known[0], self._start[0])
        q0 = np.where(known, self._start_known[1], self._start[1])
        raise0 = np.where(known, self._start_known[2], self._start[2])
        fresh = {
            "eph_t": t, "eph_xy": xy, "eph_v": v, "eph_samples": np.zeros(n, dtype=int),
            "s": np.zeros((n, 4)),               # the offset from the ephemeris, and its rate
            "P": P0, "t": t.copy(), "q": q0, "raise_above": raise0, "above": np.full(n, self._above0),
            "radius": np.full(n, self._radius0), "skips": np.zeros(n, dtype=int),
            "peak_ln": np.full(n, np.nan),       # NaN: not seen yet (the scalar's None)
            "aim_ln": np.full(n, np.nan),
            "known_rate": known,                 # started with the target's rate (an ephemeris that moves)
            "move_sums": fresh_sums(n),          # how long the dish takes to move (move_time.py)
            "lead_growth": np.zeros(n),          # s per deg of radius the lead grows by
        }
        for name, value in fresh.items():
            if which is None:
                setattr(self, name, np.array(value, copy=True))
            else:
                getattr(self, name)[sel] = value[sel]

    def _eph(self, t: np.ndarray) -> np.ndarray:
        return self.eph_xy + self.eph_v * (t - self.eph_t)[:, None]

    def _position_at(self, t: np.ndarray) -> np.ndarray:
        return self.s[:, :2] + self.s[:, 2:] * (t - self.t)[:, None]

    def _target(self, t: np.ndarray) -> np.ndarray:
        return self._eph(t) + self._position_at(t)

    def _predict_to(self, t: np.ndarray, mask: np.ndarray) -> None:
        """ConstantVelocityKF.predict_to where mask (no process noise backwards, nothing for dt = 0)."""
        dt = t - self.t
        move = mask & (dt != 0)
        dt = np.where(move, dt, 0.0)
        F, Q = kf_transition(dt, self.q)
        s = np.einsum("nij,nj->ni", F, self.s)
        P = _sandwich(F, self.P) + np.where((dt > 0)[:, None, None], Q, 0.0)
        self.s = np.where(move[:, None], s, self.s)
        self.P = np.where(move[:, None, None], P, self.P)
        self.t = np.where(move, t, self.t)

    def _fold_ephemeris(self, t: np.ndarray, sample: np.ndarray, given: np.ndarray) -> None:
        """ConscanPolicy._fold_ephemeris where given."""
        self._predict_to(t, given)
        first = given & (self.eph_samples == 0)
        self.s[:, :2] = np.where(first[:, None], self.s[:, :2] - (sample - self._eph(t)), self.s[:, :2])
        later = given & ~first & (t > self.eph_t)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = (sample - self.eph_xy) / (t - self.eph_t)[:, None]
        self.eph_v = np.where(later[:, None], rate, self.eph_v)
        self.eph_t = np.where(given, t, self.eph_t)
        self.eph_xy = np.where(given[:, None], sample, self.eph_xy)
        self.eph_samples = self.eph_samples + given

    # --- the scan: its radius, or none --------------------------------------------------
    def scan_costs(self, t_scan: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ConscanPolicy._choose_scan's comparison for every tracker, before it is made: the best
        radius of the grid (n,), its cost (n,), the no-scan option's cost (n,; what it would be where
        skipping is not allowed), whether skipping is allowed (n,), and the position variance at the
        aim without a measurement (n,: the trace of its X/Y block, deg^2)."""
        st = self.settings
        F_scan, Q_scan = kf_transition(np.maximum(t_scan - self.t, 0.0), self.q)
        P = _sandwich(F_scan, self.P) + Q_scan                                  # (n, 4, 4)

        def trace(i: int, j: int) -> np.ndarray:  # of the 2x2 block of P at (i, j), as a column
            return (P[:, i, j] + P[:, i + 1, j + 1])[:, None]

        def unmeasured_at(lead: np.ndarray) -> np.ndarray:
            """The aim's position variance with no measurement, over leads (n, k): tr(G P G^T) + the
            positions' tr(Q_aim), with G = [I, lead I] the aim's rows of F_aim."""
            return trace(0, 0) + 2 * lead * trace(0, 2) + lead ** 2 * trace(2, 2) + 2 * self.q[:, None] * lead ** 3 / 3

        may_skip = st.may_skip & (self.eph_samples > 0) & (self.skips < st.max_skips)
        unmeasured = unmeasured_at(self.lead_s[:, None])[:, 0]
        skip_cost = st.skip_factor * st.aim_weight * unmeasured
        # The radius grid, as (n, radii, ...): fit_beam_centre's covariance for three dwells at r, at the
        # level the scan points will have (the peak as the dwells on the estimate see it, less k r^2).
        r = st.radii
        var = self.ln_variance(self.peak_ln[:, None] - st.k * r ** 2)          # (n, radii)
        rho = var / (4 * st.k ** 2 * 1.5) / r ** 2                              # R = rho I, (n, radii)
        # The lead to the aim at each radius: the measured one, longer for a wider scan where the dish
        # slews at its rates (lead_growth; 0 in paper timing).
        lead = np.maximum(self.lead_s[:, None] + self.lead_growth[:, None] * (r - self.lead_radius[:, None]), 0.0)
        # The update's trace at the aim in closed form, for every radius at once (the scalar code's
        # matrices, 20 % of a scheduled env step when done as (n, radii, 4, 4) products).  With G =
        # [I, lead I] the aim's position rows of F_aim: tr(G P+ G^T) = tr(G P G^T) - tr(S^-1 B^T B),
        # B = G P[:, :2] = A + lead C, S = A + rho I, A = P_xy, C = P_vx, the 2x2 inverse written out.
        A, C = P[:, None, :2, :2], P[:, None, 2:, :2]
        B = A + lead[..., None, None] * C                                       # (n, radii, 2, 2)
        M = np.swapaxes(B, -1, -2) @ B
        unmeasured_r = unmeasured_at(lead)                                      # (n, radii)
        a, d = P[:, 0, 0][:, None] + rho, P[:, 1, 1][:, None] + rho
        b = (0.5 * (P[:, 0, 1] + P[:, 1, 0]))[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            gained = (d * M[..., 0, 0] + a * M[..., 1, 1] - b * (M[..., 0, 1] + M[..., 1, 0])) / (a * d - b * b)
        cost = 3 * r ** 2 + st.aim_weight * (unmeasured_r - gained)
        cost = np.where(np.isnan(cost), np.inf, cost)  # the scalar's `cost < best` passes a NaN over
        i = np.argmin(cost, axis=1)                    # the first of equal costs, as the scalar loop
        return r[i], cost[np.arange(self.n), i], skip_cost, may_skip, unmeasured

    def _choose_scan(self, t_scan: np.ndarray, radius_scale: np.ndarray | None = None,
                     skip_scale: np.ndarray | None = None, costs: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """ConscanPolicy._choose_scan for every tracker: scan dwells (n,) and radius (n,).  A learned
        scheduler (agent_svc/policies/schedule.py) may scale the no-scan option's cost (skip_scale,
        (n,)) and the chosen radius (radius_scale, (n,), within the grid's range); without them this
        is conscan's choice exactly.  costs: scan_costs(t_scan) as the caller already has it, from
        this same state (the scheduler's features are made of them)."""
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
        radius = np.where(scan, r_best, np.where(may_skip, 0.0, st.max_scan_radius_deg))
        return n_scans, radius

    def scan_plan(self, t_scan: np.ndarray, radius_scale: np.ndarray | None = None,
                  skip_scale: np.ndarray | None = None, costs: tuple | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ConscanPolicy.scan_plan for scans at t_scan (n,): centre X, Y (n,), radius (n,), scan dwells
        (n,); radius_scale, skip_scale and costs as _choose_scan takes them."""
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
        the first n_prev (n,) of them real) and the ephemeris at t_aim (n, 2; a non-finite row: none)."""
        n, st = self.n, self.settings
        xy = np.asarray(scan_xy, dtype=float).reshape(n, -1, 2)
        snr = np.asarray(scan_snr, dtype=float).reshape(n, -1)
        t = np.asarray(scan_t, dtype=float).reshape(n, -1)
        t_aim = np.asarray(t_aim, dtype=float).reshape(n)
        made = np.arange(xy.shape[1]) < np.asarray(n_scans).reshape(n, 1)    # (n, m)
        scanned = made.any(axis=1)
        t_ref, _ = _masked_mean(t, made)
        t_ref = np.where(scanned, t_ref, self.t)  # (a placeholder where there is no fit)
        scan_ln, _ = _mean_ln(snr, made)          # the level the fit's noise is taken at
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
        velocity = self.eph_v + self.s[:, 2:]
        z, R, ok = fit_beam_centres(xy, np.where(used, snr, np.nan), t, t_ref, c0, velocity, beamwidth_deg,
                                    np.sqrt(self.ln_variance(scan_ln)))
        ok &= scanned
        z, R, jump = cap_jumps(z, R, c0, st.max_jump)
        far = ok & st.reacquire & (jump > st.max_jump)
        # The reacquire branch: go as far as a step may, and start the filter over from there.
        self._predict_to(t_ref, ok)
        s = self.s.copy()
        s[:, :2] = z - self._eph(t_ref)
        P = self.P.copy()
        P[:, :2, :2] = np.eye(2) * st.max_jump ** 2
        P[:, :2, 2:] = P[:, 2:, :2] = 0.0
        P[:, 2:, 2:] += np.eye(2) * st.reacquire_vel_sd ** 2
        self.s = np.where(far[:, None], s, self.s)
        self.P = np.where(far[:, None, None], P, self.P)
        self.q = np.where(far, np.maximum(self.q, st.accel_psd), self.q)
        # The fit folded in, the process noise adapted, and a jump owned up to in the covariance.
        fold = ok & ~far
        innovation = z - self._target(t_ref)
        d = self._update(z - self._eph(t_ref), R, fold)
        self._adapt(d * d, fold)
        jumped = fold & (d > st.jump_gate)
        grow = (np.einsum("ni,nj->nij", innovation, innovation)
                + np.eye(2) * np.einsum("ni,ni->n", innovation, innovation)[:, None, None])
        self.P[:, :2, :2] = np.where(jumped[:, None, None], self.P[:, :2, :2] + grow, self.P[:, :2, :2])
        self.lead_s = np.where(scanned, np.maximum(t_aim - t_ref, 0.0), self.lead_s)
        self._learn_move_time(scan_xy, scan_t, n_scans, scanned)
        self.fitted, self.reacquired, self.jumped = ok, far, jumped
        if ephemeris_xy is not None:
            sample = np.asarray(ephemeris_xy, dtype=float).reshape(n, 2)
            given = np.isfinite(sample).all(axis=1)
            self._fold_ephemeris(t_aim, np.where(given[:, None], sample, 0.0), given)
        return self._target(t_aim)

    def _learn_move_time(self, scan_xy, scan_t, n_scans, scanned) -> None:
        """ConscanPolicy._learn_move_time where a scan was made: the moves between the scan points
        folded in, and the lead's growth per degree of radius."""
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
        return self._target(self.t)

    def observe_aims(self, snr: np.ndarray, n_aims: np.ndarray | None = None) -> None:
        """ConscanPolicy.observe_aims: the step's dwells on the estimate, their linear SNR (n, p), the
        first n_aims (n,) of each row real; a level below the slow mean inflates the covariance."""
        st = self.settings
        snr = np.asarray(snr, dtype=float).reshape(self.n, -1)
        real = np.ones(snr.shape, dtype=bool) if n_aims is None else \
            np.arange(snr.shape[1]) < np.asarray(n_aims).reshape(self.n, 1)
        level, count = _mean_ln(snr, real)
        seen = count > 0
        first = seen & np.isnan(self.peak_ln)
        later = seen & ~first
        drop = self.peak_ln - level
        with np.errstate(invalid="ignore", divide="ignore"):
            alarm = later & (drop > st.drop_gate * np.sqrt(self.ln_variance(level) / count))
        grow = np.eye(2) * np.where(alarm, drop / st.k, 0.0)[:, None, None]
        self.P[:, :2, :2] = np.where(alarm[:, None, None], self.P[:, :2, :2] + grow, self.P[:, :2, :2])
        self.skips = np.where(alarm, st.max_skips, self.skips)
        calm = later & ~alarm
        self.peak_ln = np.where(first, level, np.where(calm, self.peak_ln + st.level_memory * (level - self.peak_ln),
                                                       self.peak_ln))
        self.alarmed = alarm
        self.aim_ln = np.where(seen, level, np.nan)  # the mean ln SNR of these dwells (a learned scheduler's input)

    def ln_variance(self, ln_level: np.ndarray) -> np.ndarray:
        """ConscanPolicy.ln_variance of levels (any shape; NaN: not known yet)."""
        st = self.settings
        var = np.full(np.shape(ln_level), st.ln_noise_sd ** 2)
        if not st.samples_per_dwell:
            return var
        known = np.isfinite(ln_level)
        with np.errstate(over="ignore", invalid="ignore"):
            extra = estimate_ln_variance(np.exp(np.where(known, ln_level, 0.0)), st.samples_per_dwell)
        return var + np.where(known, extra, 0.0)

    # --- one tracker on live steps (n = 1) --------------------------------------------------
    def aim_step(self, step: StepInput) -> np.ndarray:
        """ConscanPolicy.aim of one tracker on a live step: the aim X/Y as (1, 2)."""
        scans = list(step.scans)
        prev = list(step.previous_aims) or ([step.previous_aim] if step.previous_aim else [])
        eph = np.full((1, 2), np.nan) if step.ephemeris_xy is None else np.array([step.ephemeris_xy], dtype=float)
        return self.aim(np.array([(d.x_deg, d.y_deg) for d in scans], dtype=float).reshape(1, -1, 2),
                        np.array([d.snr_linear for d in scans], dtype=float).reshape(1, -1),
                        np.array([d.t for d in scans], dtype=float).reshape(1, -1), np.array([len(scans)]),
                        np.array([step.t_aim]), step.beamwidth_deg,
                        np.array([(d.x_deg, d.y_deg) for d in prev], dtype=float).reshape(1, -1, 2),
                        np.array([d.snr_linear for d in prev], dtype=float).reshape(1, -1),
                        np.array([d.t for d in prev], dtype=float).reshape(1, -1), np.array([len(prev)]), eph)

    def observe_aims_step(self, dwells) -> None:
        """ConscanPolicy.observe_aims of one tracker on the live step's dwells on the estimate."""
        self.observe_aims(np.array([d.snr_linear for d in dwells], dtype=float).reshape(1, -1))

    # --- the pieces of ConscanPolicy.aim, batched --------------------------------------------
    def _update(self, z, R, mask):
        """ConstantVelocityKF.update at the filter's own time where mask; the Mahalanobis distance (n,)."""
        innov = z - self.s[:, :2]
        S = self.P[:, :2, :2] + R
        S = np.where(mask[:, None, None], S, np.eye(2))
        K = self.P[:, :, :2] @ np.linalg.inv(S)
        s = self.s + np.einsum("nij,nj->ni", K, innov)
        P = (np.eye(4) - K @ self._H_pad) @ self.P
        d = np.sqrt(np.einsum("ni,ni->n", innov, np.linalg.solve(S, innov[..., None])[..., 0]))
        self.s = np.where(mask[:, None], s, self.s)
        self.P = np.where(mask[:, None, None], P, self.P)
        return np.where(mask, d, np.nan)

    def _adapt(self, nis, mask):
        """ConscanPolicy._adapt where a fit was folded in."""
        st = self.settings
        above = (1 - st.nis_memory) * self.above + st.nis_memory * (nis > st.NIS_MEDIAN)
        lo, hi = st.q_range
        step = np.where(above < st.above_low, st.q_step, st.q_drift)
        q = np.where(above > self.raise_above, np.minimum(self.q * st.q_step, hi), np.maximum(self.q / step, lo))
        self.above = np.where(mask, above, self.above)
        self.q = np.where(mask, q, self.q)
