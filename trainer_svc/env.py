"""The training environment: the paper's scan/track step on a batch of simulated dishes.

Built from the same pieces as the simulator and the live agent: shared.physics.coords
(sky offsets, separations), shared.physics.beam (the Gaussian beam), shared.physics.noise (the
paper's noise profiles), shared.physics.observation (the scan pattern and the signal
normaliser), shared.codec (what an action means and how a step becomes the
observation: the live agent decodes and encodes with the same codec), the fit
tracker for the `assisted` mode (agent_svc.policies.fit: the fit policy
vectorised over environments, which the live `rl` policy runs with n = 1) and
the SDR estimator's statistics (shared.physics.snr.simulated_estimate), all batched
over environments with numpy (no per-environment Python loop) so that training
sees tens of thousands of steps a second in either mode.

One step (paper timing, 14 s): the dish goes to the aim point the action
chose (`paper`: displacement in sky offsets from the previous aim, at most
max_step per axis; `assisted`: a correction of the fit tracker's prediction)
and dwells there; the reward is Eq. 4 (or linear) on that dwell's true pointing
error; then the dish scans three points on a circle of the chosen radius
around the aim, which is what the next observation shows.

Eq. 4, r = 100 (1 - D/BW)^2, is defined by the paper only for D <= BW; here
it is 0 beyond (no reward for a lost source; nothing negative, so the value
function stays bounded).

Targets are drawn per episode: sidereal sources at random declinations and
hour angles (exact spherical geometry of the sky's rotation), random walks of
varied sigma_v (the simulator's walk, shared/physics/random_walk.py, heading home beyond
SKY_LIMIT_DEG), constant drifts (turning back at SKY_LIMIT_DEG, inside the
dish's range), fixed sources; with pointing_terms_deg, each dish's own
pointing model between its axes and its beam; the first aim is off the
source by up to `start_offset_deg` per axis, as after a pointing-model error.
Episodes end by truncation at `episode_steps`, never by termination.
"""

from __future__ import annotations

from typing import Literal

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from agent_svc.step import StepLayout, paper_move_s, paper_step_s
from shared.physics import beam, coords, random_walk
from shared.codec import ASSISTED, CODECS, PAPER, REWARDS, SCHEDULED, Above1, AssistedCodec, codec_from_env
from shared.fields import check_fields, integer, positive, real
from shared.config import MountConfig, ReceiverConfig, SimConfig, SiteConfig
from shared.physics.noise import NoiseModel
from shared.physics.observation import SIGNAL_FLOORS, scan_offsets_uv
from shared.physics.pointing_model import offsets_per_mount, terms_of
from shared.physics.snr import simulated_estimate

SIDEREAL_DEG_S = 360.0 / 86164.0905
KINDS = ("sidereal", "random_walk", "drift", "fixed")
# The training dishes are the paper's X-over-Y mount; their axis angles are the X/Y the env works in.
POINTING_GEOMETRY = "xy"
POINTING_TERMS = terms_of(POINTING_GEOMETRY)
MAX_POINTING_TERM_DEG = 5.0  # [sim.pointing]'s own bound on a term
Weight = real(0.0, None)
# A random walk heads home beyond this and a drift turns back at it, inside the mount's reach (StepLayout.clamp),
# so that its dish can always scan around it and an episode never scores a target that has left it.
SKY_LIMIT_DEG = 75.0
SERVO_STEP_FACTOR = 2.0  # a servo-timed step lasts up to about twice the paper's 14 s (20-30 s at 0.1 deg/s)


def fold_into(x: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """x folded into [-limit, limit] as a path that turns back at each end (a triangle wave), and the
    sign (+1 or -1) its direction has there: where a point moving along x really is, and which way."""
    phase = np.mod(x - limit, 4.0 * limit) - 2.0 * limit
    return np.abs(phase) - limit, np.where(phase >= 0.0, 1.0, -1.0)


@dataclass(frozen=True)
class EnvConfig:
    """The environment's configuration.  The action's scale (the radius, step, residual and radius
    range fields) is the codec's (shared/codec.py declares the defaults), kept flat here so that
    hyperparams.yaml and tuning override it like any other field; a model's card saves all of it."""

    episode_steps: integer(1, 1_000_000) = 256
    max_radius_deg: positive() = PAPER.max_radius_deg
    min_radius_factor: real(0.0, 1.0) = PAPER.min_radius_factor
    max_step_deg: positive() = PAPER.max_step_deg
    # What a normalised signal of 0 is in the observation (shared/physics/observation.py SignalNormaliser).
    signal_floor: Literal[SIGNAL_FLOORS] = PAPER.signal_floor
    start_offset_deg: real(0.0, 10.0) = 0.5
    kind_weights: tuple[Weight, Weight, Weight, Weight] = (0.4, 0.4, 0.15, 0.05)  # of KINDS
    sigma_v_range: tuple[real(0.0, 10.0), real(0.0, 10.0)] = (0.002, 0.025)
    tau_s: real(1e-3, 1e9) = 600.0
    max_speed_deg_s: real(0.0, 10.0) = 0.05
    drift_max_deg_s: real(0.0, 10.0) = 0.02
    min_elevation_deg: real(0.0, 89.0) = 25.0
    # `paper`: the action is the aim displacement from the previous aim and the radius factor.
    # `assisted` (the `rl` policy): the fit tracker runs alongside; the action corrects its
    # prediction by up to residual_deg and picks the scan radius in radius_range_deg.
    mode: Literal[tuple(CODECS)] = PAPER.mode
    residual_deg: positive() = ASSISTED.residual_deg
    radius_range_deg: tuple[positive(), positive()] = ASSISTED.radius_range_deg
    # "eq4"; "linear": -100 D (deg), which keeps falling outside the beam; "signal": 100 x the mean true
    # beam gain of the step's four dwells (the aim and the scans its action chose) - error_penalty x D.
    # None: the mode's own default (its codec's rewards[0]; the scheduled mode trains with "signal" only).
    reward: Literal[REWARDS] | None = None
    error_penalty: real(0.0, None) = 1000.0  # per deg of the aim's error, in the "signal" reward
    # The error the "signal" penalty counts at most (none: no cap): a lost target costs a bounded
    # amount a step, so one lost episode does not drown a batch's advantages.
    error_cap_deg: positive() | None = None
    # `scheduled`: the penalty for a target whose rate the tracker was not given (a random walk, a drift, a
    # source known only by where it starts), where the observer wants the signal more than the position
    # (none: error_penalty).
    error_penalty_free: real(0.0, None) | None = None
    # Each episode's peak SNR drawn uniformly in dB from this range (none: the receiver's peak_snr_db).
    peak_snr_db_range: tuple[real(-30.0, 80.0), real(-30.0, 80.0)] | None = None  # [receiver] peak_snr_db's range
    # `scheduled` (rl on the conscan tracker, trainer_svc/schedule_env.py): the ephemeris of a sidereal or
    # fixed target is off the truth by a constant offset of up to eph_offset_deg per axis (a pointing-model
    # error) that drifts at up to eph_drift_deg_s per axis (the model's error changes across the sky);
    # the action scales conscan's radius by up to radius_scale_max and its no-scan cost by skip_scale_max.
    eph_offset_deg: real(0.0, 10.0) = 0.5
    eph_drift_deg_s: real(0.0, 1.0) = 2e-5
    # Each episode's mount has a pointing model (shared/physics/pointing_model.py, the X/Y mount's seven terms:
    # index offsets, collimation, non-perpendicularity, tilts, droop), every coefficient drawn from
    # U(-a, a) deg with a = pointing_terms_deg, and applied as the simulator applies [sim.pointing]: the
    # beam points where the axes are plus the model's offsets there, so the error a tracker must remove
    # changes with where the source is on the sky.  0: none (and nothing drawn for it).
    pointing_terms_deg: real(0.0, MAX_POINTING_TERM_DEG) = 0.0
    radius_scale_max: Above1 = SCHEDULED.radius_scale_max
    skip_scale_max: Above1 = SCHEDULED.skip_scale_max
    # `scheduled`: the fraction of episodes in `servo` timing (shared/physics/servo.py), the rest in the paper's.
    # Under servo timing a move takes the slower axis' slew at the sim's servo rates (sim.servo's
    # preset) plus sim.settle_s, and none within the mount's default deadband; under the paper's, its
    # share of the moving period.  A dish keeps its timing for the episode.
    servo_fraction: real(0.0, 1.0) = 0.0
    # `scheduled`: the tracker counts the receiver estimator's noise (ScheduleCodec.receiver_noise).
    receiver_noise: bool = SCHEDULED.receiver_noise
    sim: SimConfig = field(default_factory=SimConfig)
    receiver: ReceiverConfig = field(default_factory=ReceiverConfig)
    site: SiteConfig = field(default_factory=SiteConfig)
    mount: MountConfig = field(default_factory=MountConfig)  # its limits bound every dwell, as on the dish

    def __post_init__(self) -> None:
        check_fields(self)  # every field's type and range; then what ties fields together
        if self.peak_snr_db_range is not None and not self.peak_snr_db_range[0] <= self.peak_snr_db_range[1]:
            raise ValueError(f"peak_snr_db_range needs lo <= hi, got {self.peak_snr_db_range!r}")
        rewards = CODECS[self.mode].rewards
        if self.reward is None:
            object.__setattr__(self, "reward", rewards[0])
        if self.reward not in rewards:
            raise ValueError(f"unknown reward {self.reward!r} for the {self.mode!r} mode; known: {', '.join(rewards)}")

    def codec(self):
        """The codec of this mode at this scale (a model's card rebuilds it from the same fields)."""
        return codec_from_env(dataclasses.asdict(self))


def eq4_reward(error_deg: np.ndarray, beamwidth_deg: float) -> np.ndarray:
    """Paper Eq. 4 inside the beam, 0 outside it."""
    d = np.asarray(error_deg) / beamwidth_deg
    return np.where(d <= 1.0, 100.0 * (1.0 - d) ** 2, 0.0)


def reward_of(error_deg: np.ndarray, cfg: "EnvConfig", step_gain: np.ndarray | None = None,
              penalty: np.ndarray | None = None) -> np.ndarray:
    """The step's reward from its aim dwell's true error and (signal) the mean true gain of its dwells.

    "signal" is what an observer keeps: the signal collected over the step (the paper's SNR reward,
    Eq. 4, is in the same spirit), with a linear error penalty that keeps the error bounded: at a
    2 deg beam a 0.05 deg error costs 0.2 % of the signal, too little to steer by alone (`rl` trained
    300k steps with 100 / deg learned the narrowest scan, and an MAE of 0.024-0.08 deg in the bench's
    scenarios).  1000 / deg makes 0.01 deg of error worth 10 % of the signal."""
    if cfg.reward == "linear":
        return -100.0 * np.asarray(error_deg)
    if cfg.reward == "signal":
        counted = np.asarray(error_deg) if cfg.error_cap_deg is None else np.minimum(error_deg, cfg.error_cap_deg)
        return 100.0 * np.asarray(step_gain) - (cfg.error_penalty if penalty is None else penalty) * counted
    return eq4_reward(error_deg, cfg.sim.beamwidth_deg)


class TrackBatch:
    """n independent dishes and targets stepping together."""

    def __init__(self, n: int, cfg: EnvConfig = EnvConfig(), seed: int | None = None):
        self._init_world(n, cfg, seed)
        self.codec = cfg.codec()
        self.assisted = isinstance(self.codec, AssistedCodec)
        if self.assisted:
            from agent_svc.policies.fit import FitBatch, FitSettings, ln_noise_sd

            self.tracker = FitBatch(n, FitSettings(ln_noise_sd=ln_noise_sd(cfg.sim.snr_acc)))
        self.norm = self.codec.normaliser(n)
        z = np.zeros(n)
        self.aim = np.zeros((n, 2))      # commanded aim X/Y
        self.prev_step_uv = np.zeros((n, 2))
        self.aim_level_raw = z.copy()
        self.radius_factor = np.full(n, self.codec.initial_radius_factor)
        self.radius_deg = self.codec.radius_deg(self.radius_factor)
        self.aim_enc = np.zeros((n, 2))
        self.aim_t = z.copy()
        self.pred = np.zeros((n, 2))
        self.pred_vel = np.zeros((n, 2))
        self.last_error = z.copy()
        self.scan_gain = z.copy()        # mean true beam gain of the last scan's three dwells
        self.step_gain = z.copy()        # and of the last step's four (the aim and that scan)
        self.last_obs = np.zeros((n, self.codec.builder.size), dtype=np.float32)

    def _init_world(self, n: int, cfg: EnvConfig, seed: int | None) -> None:
        """The dishes and their targets, whatever the protocol that steps them."""
        self.n, self.cfg = n, cfg
        self.rng = np.random.default_rng(seed)
        self.noise = NoiseModel(cfg.sim, self.rng)
        self.layout = StepLayout.of(cfg.mount, cfg.max_step_deg)
        self.move_s = paper_move_s(cfg.sim)
        self.dwell_s = cfg.sim.dwell_s
        z = np.zeros(n)
        self.kind = np.zeros(n, dtype=int)
        self._index_kinds()
        self.t = z.copy()
        self.steps = np.zeros(n, dtype=int)
        self.dec, self.ha0 = z.copy(), z.copy()
        self.p0 = np.zeros((n, 2))       # drift / fixed / walk position
        self.v = np.zeros((n, 2))        # drift / walk velocity
        self.sigma_v = z.copy()
        self.walk_t = z.copy()
        self.peak_snr = np.full(n, 10 ** (cfg.receiver.peak_snr_db / 10))
        self.pointing_terms = np.zeros((n, len(POINTING_TERMS)))  # each mount's model, deg

    # --- targets -------------------------------------------------------------------------
    def _draw_targets(self, idx: np.ndarray) -> None:
        c, rng, m = self.cfg, self.rng, len(idx)
        w = np.asarray(c.kind_weights, dtype=float)
        self.kind[idx] = rng.choice(len(KINDS), size=m, p=w / w.sum())
        self._index_kinds()
        lat, step_s = c.site.lat_deg, paper_step_s(c.sim)
        # Sidereal: a declination and hour angle where the source stays high for the episode.
        for i in idx:
            for _ in range(100):
                dec = rng.uniform(-60.0, 80.0)
                ha = rng.uniform(-90.0, 60.0)
                span = ha + SIDEREAL_DEG_S * step_s * c.episode_steps
                el = np.degrees(np.arcsin(coords.hadec_to_enu(np.array([ha, span]), dec, lat)[:, 2]))
                if el.min() >= c.min_elevation_deg:
                    break
            self.dec[i], self.ha0[i] = dec, ha
        start = rng.uniform(-40.0, 40.0, size=(m, 2))
        self.p0[idx] = start
        sig = rng.uniform(*c.sigma_v_range, size=m)
        self.sigma_v[idx] = sig
        kinds = self.kind[idx]
        v = np.where((kinds == 1)[:, None], rng.standard_normal((m, 2)) * sig[:, None],
                     rng.uniform(-c.drift_max_deg_s, c.drift_max_deg_s, size=(m, 2)))
        self.v[idx] = np.where((kinds == 3)[:, None], 0.0, v)
        # A drift starts where its whole episode's path stays inside the sky (turning back at its edge
        # is a reversal no source makes); SERVO_STEP_FACTOR allows for the longer steps of servo timing.
        travel = self.v[idx] * (c.episode_steps * step_s * SERVO_STEP_FACTOR)
        lo, hi = -SKY_LIMIT_DEG - np.minimum(travel, 0.0), SKY_LIMIT_DEG - np.maximum(travel, 0.0)
        fits = (kinds == 2)[:, None] & (lo <= hi)
        self.p0[idx] = np.where(fits, np.clip(self.p0[idx], lo, hi), self.p0[idx])
        self.walk_t[idx] = 0.0
        if c.peak_snr_db_range is not None:
            self.peak_snr[idx] = 10 ** (rng.uniform(*c.peak_snr_db_range, size=m) / 10)
        if c.pointing_terms_deg > 0:
            a = c.pointing_terms_deg
            self.pointing_terms[idx] = rng.uniform(-a, a, size=(m, len(POINTING_TERMS)))

    def _index_kinds(self) -> None:
        """The rows of each kind of target (KINDS' order), kept for target_xy, which every dwell asks:
        only _draw_targets changes a target's kind."""
        self.rows_of_kind = tuple(np.flatnonzero(self.kind == k) for k in range(len(KINDS)))

    def _sidereal_xy(self, t: np.ndarray, out: np.ndarray) -> None:
        """X/Y of the sidereal targets at times t (n,), written into their rows of out (n, 2)."""
        sid = self.rows_of_kind[0]
        if sid.size:
            x, y = coords.hadec_to_xy(self.ha0[sid] + SIDEREAL_DEG_S * t[sid], self.dec[sid], self.cfg.site.lat_deg)
            out[sid, 0], out[sid, 1] = x, y

    def target_xy(self, t: np.ndarray) -> np.ndarray:
        """True X/Y of each target at times t (n,); random walks advance, so t must not decrease."""
        out = np.empty((self.n, 2))
        self._sidereal_xy(t, out)
        _, walk, drift, fixed = self.rows_of_kind
        if walk.size:
            # The simulator's walk (shared/physics/random_walk.py), over each dish's time since its last dwell.
            t_walk = t[walk]
            dt = np.maximum(t_walk - self.walk_t[walk], 0.0)[:, None]
            a, a_home, kick_sd = random_walk.coefficients(dt, self.cfg.tau_s)
            kick = self.rng.standard_normal((walk.size, 2)) * self.sigma_v[walk][:, None] * kick_sd
            p, v = random_walk.step(self.p0[walk], self.v[walk], kick, a, a_home, dt, self.cfg.max_speed_deg_s,
                                    SKY_LIMIT_DEG)
            self.p0[walk] = out[walk] = p
            self.v[walk] = v
            self.walk_t[walk] = t_walk
        if drift.size:
            out[drift] = fold_into(self.p0[drift] + self.v[drift] * t[drift][:, None], SKY_LIMIT_DEG)[0]
        if fixed.size:
            out[fixed] = self.p0[fixed]
        return out

    # --- hardware ------------------------------------------------------------------------
    def beam_xy(self, axes_xy: np.ndarray) -> np.ndarray:
        """Where each dish's beam points with its axes at axes_xy (n, 2): the axes plus its pointing
        model's offsets there (sim_svc/world.py's PointingModel.beam_axes, batched over dishes)."""
        if self.cfg.pointing_terms_deg == 0:
            return axes_xy
        d1, d2 = offsets_per_mount(POINTING_GEOMETRY, axes_xy[:, 0], axes_xy[:, 1], self.pointing_terms)
        return axes_xy + np.stack([d1, d2], axis=-1)

    def _dwell(self, commanded: np.ndarray, t_mid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point at commanded X/Y (n, 2) and dwell: (encoder X/Y, measured SNR, true error)."""
        true = self.noise.true_position(commanded)
        enc = self.noise.encoder_reading(true)
        tgt = self.target_xy(t_mid)
        sky = self.beam_xy(true)
        err = coords.separation_deg(sky[:, 0], sky[:, 1], tgt[:, 0], tgt[:, 1])
        snr = (self.peak_snr * self.noise.signal_factor(self.n)
               * beam.gain(err, self.cfg.sim.beamwidth_deg))
        return enc, simulated_estimate(snr, self.cfg.receiver.samples_per_dwell, self.rng), err

    def _move_and_dwell(self, move_s, commanded: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move for move_s, then dwell at commanded X/Y (n, 2): _dwell's readings and the dwell's mid-time (n,)."""
        self.t = self.t + move_s + self.dwell_s / 2
        t_mid = self.t.copy()
        enc, snr, err = self._dwell(commanded, t_mid)
        self.t = self.t + self.dwell_s / 2
        return enc, snr, err, t_mid

    def _scan(self) -> np.ndarray:
        """Scan around the current aim; returns the observation."""
        uv = scan_offsets_uv(self.radius_deg)                     # (n, 3, 2)
        enc_xy = np.empty_like(uv)
        t_mid = np.empty((self.n, 3))
        levels = np.empty((self.n, 3))
        gains = np.empty((self.n, 3))
        points = self.layout.clamp(np.stack(coords.from_local_offsets(self.aim[:, None, 0], self.aim[:, None, 1],
                                                                      uv[..., 0], uv[..., 1]), -1))
        for k in range(3):
            enc_xy[:, k], levels[:, k], err, t_mid[:, k] = self._move_and_dwell(self.move_s, points[:, k])
            gains[:, k] = beam.gain(err, self.cfg.sim.beamwidth_deg)
        self.scan_gain = gains.mean(axis=1)
        fit = {}
        if self.assisted:
            self._assist(enc_xy, levels, t_mid)
            fit = {"pred": self.pred, "velocity": self.pred_vel}
        self.last_obs = self.codec.encode(self.aim, enc_xy, levels, self.aim_level_raw, self.norm, self.prev_step_uv,
                                          self.radius_factor, **fit)
        return self.last_obs

    def _assist(self, enc_xy: np.ndarray, levels: np.ndarray, t_mid: np.ndarray) -> None:
        """The fit tracker's prediction for the coming aim, from this scan and the last aim dwell
        (all environments in one batched call: the live `rl` policy runs the same tracker with n = 1)."""
        t_aim = self.t + self.move_s + self.dwell_s / 2
        self.pred = self.tracker.aim(enc_xy, levels, t_mid, t_aim, self.cfg.sim.beamwidth_deg,
                                     self.aim_enc, self.aim_level_raw, self.aim_t)
        self.pred_vel = self.tracker.velocity

    # --- the step ------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """New targets for every environment (episodes all last episode_steps, so they end together)."""
        idx = np.arange(self.n)
        self._draw_targets(idx)
        self.t[:] = 0.0
        self.steps[:] = 0
        self.norm.reset()
        off = self.rng.uniform(-self.cfg.start_offset_deg, self.cfg.start_offset_deg, size=(self.n, 2))
        self.aim = self.layout.clamp(self.target_xy(self.t) + off)
        self.prev_step_uv[:] = 0.0
        self.radius_factor[:] = self.codec.initial_radius_factor
        self.radius_deg[:] = self.codec.radius_deg(self.radius_factor)
        if self.assisted:
            self.tracker.reset(self.aim, self.t)
        # A first dwell at the start point gives the previous-aim level.
        self.aim_enc, self.aim_level_raw, self.last_error, self.aim_t = self._move_and_dwell(0.0, self.aim)
        return self._scan()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Apply actions (n, 3) in [-1, 1] as the codec decodes them (the aim, within the mount's
        limits, and the next scan radius); returns (obs, reward, error_deg, truncated)."""
        self.aim, self.prev_step_uv, self.radius_factor, self.radius_deg = self.codec.decode(
            action, self.aim, self.pred if self.assisted else None, clamp=self.layout.clamp)
        self.aim_enc, self.aim_level_raw, err, self.aim_t = self._move_and_dwell(self.move_s, self.aim)
        self.last_error = err
        obs = self._scan()
        # The step's four dwells, equally long: the aim and the scan its action chose.
        self.step_gain = (beam.gain(err, self.cfg.sim.beamwidth_deg) + 3.0 * self.scan_gain) / 4.0
        reward = reward_of(err, self.cfg, self.step_gain)
        self.steps += 1
        truncated = self.steps >= self.cfg.episode_steps
        return obs, reward, err, truncated
