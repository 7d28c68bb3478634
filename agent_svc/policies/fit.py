"""`fit`: a log-domain least-squares fit of the Gaussian beam to the step's dwells,
smoothed by a constant-velocity Kalman filter that predicts to the next aim time.

For a circular Gaussian beam, ln S_i = A - k |p_i - c|^2 with k = 4 ln2 / BW^2,
which is linear in (A - k|c|^2, c):

    ln S_i + k |p_i|^2 = a + 2k p_i . c

so the three scan dwells and the previous aim dwell give a 4 x 3 least-squares
problem.  Positions are local sky offsets (u, v) around the predicted target
(shared.physics.coords.local_offsets) so the beam is circular in them, and each dwell
is moved back along the predicted velocity to one reference time, because the
target moves between the dwells.  The noise of ln S is the paper's U(0.95, 1)
factor, sd ~ 0.0148; the covariance of c follows from it.

The tracker exists once, for n dishes along a leading axis (FitBatch): the training
environment's `assisted` mode runs n of them, and the live policy (FitPolicy, and the
`rl` policy on it) is the n = 1 view.  Where a dish's dwells cannot pin the centre down
(non-positive or non-finite SNRs left out, fewer than three left, an ill-conditioned
system, non-finite positions or times) a mask leaves that dish's filter as it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent_svc.policies.base import OneTracker, ScanPlan, StepInput, step_arrays
from agent_svc.policies.kalman import ConstantVelocityFilters, initial_covariance
from shared.physics import beam, coords
from shared.physics.noise import measuring_ln_sd

MAX_CONDITION = 1e10  # the normal equations' largest condition number for a fit
NIS_CAP = 50.0        # one step's normalised innovation squared counts at most this


def ln_noise_sd(snr_acc: float) -> float:
    """sd of ln U(snr_acc, 1), the paper's measuring factor (0.0148 at 0.95); floored for snr_acc = 1."""
    return max(measuring_ln_sd(snr_acc), 1e-3)


LN_NOISE_SD = ln_noise_sd(0.95)


@dataclass(frozen=True)
class FitSettings:
    scan_radius_deg: float = 1.0
    accel_psd: float = 1e-8                   # the filter's starting process noise, deg^2/s^3
    initial_sd_deg: float = 0.5
    initial_vel_sd: float = 0.02              # deg/s
    max_jump_deg: float = 1.0                 # a fit farther than this from the prediction is capped
    use_previous_aim: bool = True             # the last aim dwell joins the fit
    adaptive: bool = True                     # the process noise follows the NIS
    accel_psd_range: tuple[float, float] = (1e-10, 1e-5)
    ln_noise_sd: float = LN_NOISE_SD
    # A consistent filter's NIS averages 2 (two dimensions): persistently more means the target
    # manoeuvres more than the filter allows for, less means it is smoother.
    nis_high: float = 2.6
    nis_low: float = 1.6
    q_step: float = 1.15


def offsets_at(xy, t, t_ref, c0, velocity):
    """Dwells at xy (n, m, 2), times t (n, m), as local sky offsets (u, v) (n, m each) around c0
    (n, 2), each moved back along velocity (n, 2) to t_ref (n,): where the beam is circular, at one
    time."""
    p = xy - velocity[:, None] * (t - t_ref[:, None])[..., None]
    with np.errstate(invalid="ignore"):
        return coords.local_offsets(c0[:, None, 0], c0[:, None, 1], p[..., 0], p[..., 1])


def fit_beam_centres(xy, snr, t, t_ref, c0, velocity, beamwidth_deg, ln_noise_sd):
    """The beam centre of n dishes, each moving at its own velocity (n, 2), from its dwells'
    positions xy (n, m, 2), linear SNRs (n, m) and times (n, m): the centre (n, 2) at t_ref (n,),
    its covariance (n, 2, 2) and whether the fit exists (n,).  ln_noise_sd: one, or (n,) each its
    own.  Where it does not (fewer than three usable dwells, an ill-conditioned system), the centre
    is c0 and the covariance the identity.  A non-positive or NaN SNR leaves a dwell out."""
    n = len(c0)
    k = beam.log_gain_curvature(beamwidth_deg)
    usable = (snr > 0) & np.isfinite(snr)
    u, v = offsets_at(xy, t, t_ref, c0, velocity)
    rows = np.stack([np.ones_like(u), 2 * k * u, 2 * k * v], axis=-1)
    rhs = np.log(np.where(usable, snr, 1.0)) + k * (u * u + v * v)
    rows = np.where(usable[..., None], rows, 0.0)
    rhs = np.where(usable, rhs, 0.0)
    AtA = np.einsum("nmi,nmj->nij", rows, rows)
    Atb = np.einsum("nmi,nm->ni", rows, rhs)
    ok = (usable.sum(axis=1) >= 3) & np.isfinite(AtA).all(axis=(1, 2)) & np.isfinite(Atb).all(axis=1)
    AtA = np.where(ok[:, None, None], AtA, np.eye(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        ok &= ~(np.linalg.cond(AtA) > MAX_CONDITION)
    AtA = np.where(ok[:, None, None], AtA, np.eye(3))
    Atb = np.where(ok[:, None], Atb, 0.0)
    sol = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    cov_uv = np.linalg.inv(AtA)[:, 1:, 1:] * np.reshape(np.asarray(ln_noise_sd, dtype=float) ** 2, (-1, 1, 1))
    c0_safe = np.where(np.isfinite(c0), c0, 0.0)
    cx, cy = coords.from_local_offsets(c0_safe[:, 0], c0_safe[:, 1], sol[:, 1], sol[:, 2])
    scale = np.stack([np.ones(n), 1.0 / np.cos(np.radians(c0_safe[:, 0]))], axis=-1)
    R = cov_uv * scale[:, :, None] * scale[:, None, :]
    z = np.where(ok[:, None], np.stack([cx, cy], axis=-1), c0)
    R = np.where(ok[:, None, None], R, np.eye(2))
    return z, R, ok


def cap_jumps(z: np.ndarray, R: np.ndarray, c0: np.ndarray, max_jump_deg: float):
    """A fit far outside the scan circle is an extrapolation: the fits z (n, 2) and covariances
    R (n, 2, 2) trusted only up to max_jump_deg from c0 (n, 2), and the jump (n,) each asked for."""
    off = z - c0
    jump = np.hypot(off[:, 0], off[:, 1])
    far = jump > max_jump_deg
    scale = np.where(far, max_jump_deg / np.where(far, jump, 1.0), 1.0)
    z = np.where(far[:, None], c0 + off * scale[:, None], z)
    R = np.where(far[:, None, None], R + np.eye(2) * (jump ** 2)[:, None, None], R)
    return z, R, jump


class FitBatch:
    """n fit trackers stepping together; positions are mount X/Y (deg), times seconds."""

    def __init__(self, n: int, settings: FitSettings = FitSettings()):
        self.n = n
        self.settings = settings
        self.kf = ConstantVelocityFilters(n)
        self.reset(np.zeros((n, 2)), np.zeros(n))

    def reset(self, xy: np.ndarray, t: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start every tracker from X/Y (n, 2) at times t (n,), moving at velocity (n, 2) deg/s (0 without)."""
        st, n = self.settings, self.n
        s = np.zeros((n, 4))
        s[:, :2] = xy
        if velocity is not None:
            s[:, 2:] = velocity
        P = np.broadcast_to(initial_covariance(st.initial_sd_deg, st.initial_vel_sd), (n, 4, 4))
        self.kf.reset(s, P, np.array(t, dtype=float).reshape(n), np.full(n, st.accel_psd), np.ones(n, dtype=bool))
        self.nis = np.full(n, 2.0)

    def position_at(self, t: np.ndarray) -> np.ndarray:
        """Predicted X/Y (n, 2) at times t (n,)."""
        return self.kf.position_at(t)

    @property
    def velocity(self) -> np.ndarray:
        """The filters' X/Y rates (n, 2), deg/s."""
        return self.kf.s[:, 2:].copy()

    def estimate(self) -> np.ndarray:
        """The current estimates X/Y (n, 2)."""
        return self.position_at(self.kf.t)

    def aim(self, scan_xy: np.ndarray, scan_snr: np.ndarray, scan_t: np.ndarray, t_aim: np.ndarray,
            beamwidth_deg: float, prev_xy: np.ndarray | None = None, prev_snr: np.ndarray | None = None,
            prev_t: np.ndarray | None = None) -> np.ndarray:
        """The aim X/Y (n, 2) for the coming dwells at t_aim (n,), from this step's m scan dwells
        (measured X/Y (n, m, 2), linear SNR (n, m), mid-times (n, m); three in the paper's protocol)
        and, where given, the previous aim's dwell (X/Y (n, 2), SNR (n,), time (n,); a NaN SNR
        leaves a tracker's out)."""
        st = self.settings
        xy, snr, t = np.asarray(scan_xy, dtype=float), np.asarray(scan_snr, dtype=float), np.asarray(scan_t, dtype=float)
        t_ref = t.mean(axis=1)
        if prev_snr is not None and st.use_previous_aim:
            xy = np.concatenate([xy, np.asarray(prev_xy, dtype=float).reshape(self.n, 1, 2)], axis=1)
            snr = np.concatenate([snr, np.asarray(prev_snr, dtype=float).reshape(self.n, 1)], axis=1)
            t = np.concatenate([t, np.asarray(prev_t, dtype=float).reshape(self.n, 1)], axis=1)
        c0 = self.position_at(t_ref)
        z, R, ok = fit_beam_centres(xy, snr, t, t_ref, c0, self.kf.s[:, 2:], beamwidth_deg, st.ln_noise_sd)
        z, R, _ = cap_jumps(z, R, c0, st.max_jump_deg)
        self.kf.predict_to(t_ref, ok)
        d = self.kf.update(z, R, ok)
        if st.adaptive:
            self._adapt(d * d, ok)
        return self.position_at(t_aim)

    def aim_step(self, step: StepInput) -> np.ndarray:
        """aim of one tracker (n = 1) on a live step: the aim X/Y as (1, 2)."""
        xy, snr, t = step_arrays(step.scans)
        prev = step.previous_aim
        return self.aim(xy, snr, t, np.array([step.t_aim]), step.beamwidth_deg,
                        *(step_arrays([prev]) if prev is not None else ()))

    def _adapt(self, nis, ok):
        """Fit the process noise to the target, where a fit was folded in: the NIS' running mean
        against its band."""
        st = self.settings
        nis = np.where(ok, 0.9 * self.nis + 0.1 * np.minimum(nis, NIS_CAP), self.nis)
        lo, hi = st.accel_psd_range
        q = self.kf.q
        q = np.where(nis > st.nis_high, np.minimum(q * st.q_step, hi),
                     np.where(nis < st.nis_low, np.maximum(q / st.q_step, lo), q))
        self.kf.q = np.where(ok, q, self.kf.q)
        self.nis = nis


class FitPolicy(OneTracker):
    """The live `fit` policy: FitBatch with n = 1."""

    name = "fit"
    needs_ephemeris = False

    def __init__(self, **settings):
        super().__init__(FitBatch(1, FitSettings(**settings)))

    def scan_plan(self, t_scan):
        x, y = self.batch.position_at(np.array([t_scan]))[0]
        return ScanPlan(float(x), float(y), self.max_scan_radius_deg)
