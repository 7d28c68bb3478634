"""The training environment of the scheduled mode: `rl` planning the conscan tracker's scans.

One step is the live session's step (agent_svc/session.py), for n dishes at once: the policy plans
the scan (conscan's comparison, scaled by the action: shared/codec.py ScheduleCodec), the dish
scans the plan's points (three, or none), the tracker aims (its fit folded into its filter, the
ephemeris folded in), the dish goes there within the largest step and dwells, then spends the
dwells it did not scan on the estimate, re-aimed for each; the tracker watches their level.  Paper
timing: every move takes moving_period_s / moves_per_step and every dwell dwell_s, so a step is
four moves and four dwells whatever the allocation.  Servo timing (a `servo_fraction` of the
episodes): a move takes what the axes need (shared/physics/servo.py's TimingModel: the slower axis' slew
at the sim's servo rates, plus settling; nothing within the mount's deadband), so a step's length
follows its scan radius and the target's motion, and the scan-to-aim lead is each dish's own.

The reward is the signal the step's four dwells collect, 100 x their mean true beam gain, less
error_penalty x the mean true error of its dwells on the estimate (deg), as in TrackBatch's
"signal" reward; error_penalty_free where the tracker was not given the target's rate.

The world is TrackBatch's (targets, noise, the beam, the SDR's estimate, and with pointing_terms_deg
each dish's own pointing model, so the beam is off where the axes say by an amount that changes with
where the source is).  A sidereal or fixed target has an ephemeris, off the truth by a per-episode
offset that drifts slowly; the tracker starts from it with its rate, as a session with knowledge =
"ephemeris" does.  A random walk or a drift has none: the tracker starts near it, at rest, and the
"ephemeris" is where it was at the start, as in a session with knowledge = "start".
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agent_svc.policies.base import SCAN_POINTS
from agent_svc.policies.conscan import ConscanBatch, conscan_settings
from agent_svc.step import first_lead_s, reaims
from shared.physics import beam
from shared.physics.servo import TimingModel
from trainer_svc.env import EnvConfig, TrackBatch, reward_of

RATE_BASELINE_S = 10.0  # the ephemeris' rate at the start, over this (as the session measures it)
HAS_EPHEMERIS = (0, 3)  # sidereal and fixed targets (KINDS' indices)


class ScheduleBatch(TrackBatch):
    """n dishes, each with a conscan tracker whose scans the action schedules."""

    def __init__(self, n: int, cfg: EnvConfig = EnvConfig(mode="scheduled"), seed: int | None = None):
        self._init_world(n, cfg, seed)
        self.servo = np.zeros(n, dtype=bool)                 # this episode in servo timing
        self.timing = TimingModel(cfg.sim)
        self.rates = np.minimum(cfg.sim.servo_rates, cfg.mount.axis_rates)  # deg/s per axis, as the mount drives
        self.at = np.zeros((n, 2))                           # where each dish was last commanded
        self.codec = cfg.codec()
        self.tracker = ConscanBatch(n, conscan_settings(dataclasses.asdict(cfg)))
        self.bw = cfg.sim.beamwidth_deg
        self.lead_s = first_lead_s(cfg.sim)
        self.has_eph = np.zeros(n, dtype=bool)
        self.eph_offset = np.zeros((n, 2))
        self.eph_drift = np.zeros((n, 2))
        self.start_truth = np.zeros((n, 2))
        self.last_aim_enc = np.zeros((n, 2))                # where the last dwell on the estimate was
        self.prev = (np.zeros((n, SCAN_POINTS + 1, 2)), np.ones((n, SCAN_POINTS + 1)),
                     np.zeros((n, SCAN_POINTS + 1)), np.ones(n, dtype=int))
        self.last_error = np.zeros(n)
        self.step_gain = np.zeros(n)
        self.n_scans = np.full(n, SCAN_POINTS)
        self.radius_deg = np.zeros(n)

    # --- the ephemeris ---------------------------------------------------------------------
    def ephemeris(self, t: np.ndarray) -> np.ndarray:
        """What the session passes as the ephemeris at t (n,), X/Y (n, 2): the truth less the offset;
        where there is none, the target's position at the start (a session with knowledge = "start"
        passes that every step; target_xy advances random walks, so it is not asked here)."""
        truth = self._static_truth(t)
        known = truth - self.eph_offset - self.eph_drift * t[:, None]
        return np.where(self.has_eph[:, None], known, self.start_truth)

    def _static_truth(self, t: np.ndarray) -> np.ndarray:
        """X/Y of the sidereal and fixed targets at t (the others' rows are meaningless)."""
        out = self.p0.copy()
        self._sidereal_xy(t, out)
        return out

    # --- dwells ------------------------------------------------------------------------------
    def move_s_to(self, target: np.ndarray) -> np.ndarray:
        """Each dish's move time (n,) from where it was commanded to target (n, 2): its timing's."""
        return self.timing.move_durations(self.at, target, self.rates, self.servo, self.cfg.mount.deadband_deg)

    def _dwell_where(self, xy: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move to xy (n, 2) and dwell, where mask (n,); elsewhere the clock stands.  Returns the
        encoder X/Y, measured SNR, true error and mid-time (n,) of the dwells made."""
        target = self.layout.clamp(xy)
        self.t = self.t + np.where(mask, self.move_s_to(target) + self.dwell_s / 2, 0.0)
        self.at = np.where(mask[:, None], target, self.at)
        t_mid = self.t.copy()
        enc, snr, err = self._dwell(target, t_mid)
        self.t = self.t + np.where(mask, self.dwell_s / 2, 0.0)
        return enc, snr, err, t_mid

    def observe(self) -> np.ndarray:
        """The observation before the next plan; its costs are kept for that plan (nothing changes the
        tracker between them)."""
        self.costs = self.tracker.scan_costs(self.t + self.lead_s / 2)
        return self.codec.features(self.tracker, self.costs, self.steps, self.bw)

    # --- the episode -----------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        n, c, rng = self.n, self.cfg, self.rng
        idx = np.arange(n)
        self._draw_targets(idx)
        self.t[:] = 0.0
        self.steps[:] = 0
        self.has_eph = np.isin(self.kind, HAS_EPHEMERIS)
        self.eph_offset = rng.uniform(-c.eph_offset_deg, c.eph_offset_deg, size=(n, 2))
        self.eph_drift = rng.uniform(-c.eph_drift_deg_s, c.eph_drift_deg_s, size=(n, 2))
        self.start_truth = self.target_xy(self.t)
        eph0 = self.ephemeris(self.t)
        ahead = self.ephemeris(self.t + RATE_BASELINE_S)
        near = self.start_truth + rng.uniform(-c.start_offset_deg, c.start_offset_deg, size=(n, 2))
        start = self.layout.clamp(np.where(self.has_eph[:, None], eph0, near))
        velocity = np.where(self.has_eph[:, None], (ahead - eph0) / RATE_BASELINE_S, 0.0)
        self.servo = rng.random(n) < c.servo_fraction if c.servo_fraction > 0 else np.zeros(n, dtype=bool)
        self.at = start.copy()
        self.lead_s = first_lead_s(c.sim)
        self.tracker.reset(start, self.t, velocity)
        # The first dwell, at the start: the first step's previous aim.
        enc, snr, self.last_error, t_mid = self._move_and_dwell(0.0, start)
        self.prev = (enc[:, None].repeat(SCAN_POINTS + 1, axis=1), snr[:, None].repeat(SCAN_POINTS + 1, axis=1),
                     t_mid[:, None].repeat(SCAN_POINTS + 1, axis=1), np.ones(n, dtype=int))
        self.last_aim_enc = enc
        return self.observe()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One session step with actions (n, 2) in [-1, 1]; returns (obs, reward, error_deg, truncated),
        error_deg the mean true error of the step's dwells on the estimate."""
        n, tr = self.n, self.tracker
        radius_scale, skip_scale = self.codec.decode(action)
        cx, cy, radius, n_scans = tr.scan_plan(self.t + self.lead_s / 2, radius_scale, skip_scale, self.costs)
        self.n_scans, self.radius_deg = n_scans, radius
        scanning = n_scans > 0
        scan_xy, scan_snr, scan_t = np.zeros((n, SCAN_POINTS, 2)), np.ones((n, SCAN_POINTS)), np.zeros((n, SCAN_POINTS))
        gains = np.zeros((n, SCAN_POINTS + 1))
        points = self.layout.scan_points(np.column_stack([cx, cy]), radius)  # (n, 3, 2)
        for k in range(SCAN_POINTS):
            enc, snr, err, t_mid = self._dwell_where(points[:, k], scanning)
            scan_xy[:, k], scan_snr[:, k], scan_t[:, k] = enc, snr, t_mid
            gains[:, k + 1] = beam.gain(err, self.bw)
        t_scan_end = self.t.copy()
        t_aim = self.t + self.lead_s
        prev_xy, prev_snr, prev_t, n_prev = self.prev
        aim = tr.aim(scan_xy, scan_snr, scan_t, n_scans, t_aim, self.bw, prev_xy, prev_snr, prev_t, n_prev,
                     self.ephemeris(t_aim))
        aim = self.layout.on_estimate(self.last_aim_enc, aim)
        everyone = np.ones(n, dtype=bool)
        enc0, snr0, err0, t0 = self._dwell_where(aim, everyone)
        gains[:, 0] = beam.gain(err0, self.bw)
        # The session's aim_lead_s, measured each step: the same for every dish in paper timing (kept
        # a scalar there, as before), each dish's own in servo timing.
        lead = t0 - t_scan_end
        paper = float(np.median(lead[~self.servo])) if not self.servo.all() else 0.0
        self.lead_s = np.where(self.servo, lead, paper) if self.servo.any() else paper
        aims_xy, aims_snr, aims_t = [enc0], [snr0], [t0]
        errors, count = err0.copy(), np.ones(n)
        on_estimate = ~scanning
        for k in range(SCAN_POINTS):  # as many as reaims(n_scans): all of them where it did not scan
            xy = self.layout.on_estimate(enc0, tr.aim_at(self.t + self.lead_s))
            enc, snr, err, t_mid = self._dwell_where(xy, on_estimate)
            aims_xy.append(enc), aims_snr.append(snr), aims_t.append(t_mid)
            gains[:, k + 1] = np.where(on_estimate, beam.gain(err, self.bw), gains[:, k + 1])
            errors += np.where(on_estimate, err, 0.0)
            count += on_estimate
        n_aims = 1 + reaims(n_scans)  # the aim dwell and the re-aims
        aims_snr = np.stack(aims_snr, axis=1)
        tr.observe_aims(aims_snr, n_aims)
        # The last dwell on the estimate is the next step's origin (session: prev_aims[-1]).
        aims_xy = np.stack(aims_xy, axis=1)
        last = n_aims - 1
        self.last_aim_enc = aims_xy[np.arange(n), last]
        self.prev = (aims_xy, aims_snr, np.stack(aims_t, axis=1), n_aims)
        self.last_error = errors / count
        self.step_gain = gains.mean(axis=1)
        c = self.cfg
        free = c.error_penalty if c.error_penalty_free is None else c.error_penalty_free
        reward = reward_of(self.last_error, c, self.step_gain, np.where(tr.known_rate, c.error_penalty, free))
        self.steps += 1
        truncated = self.steps >= self.cfg.episode_steps
        return self.observe(), reward, self.last_error, truncated
