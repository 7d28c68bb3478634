"""The `fit` tracker (agent_svc/policies/fit.py) vectorised over n independent trackers.

One call of FitBatch.aim does for every tracker what FitPolicy.aim does for one:
the log-domain least-squares fit of the beam centre to the step's dwells
(fit_beam_centre), the cap on a fit far from the prediction (cap_jump), the
constant-velocity Kalman update (kalman.ConstantVelocityKF) and the NIS
adaptation of its process noise (FitPolicy._adapt), with the 3x3 normal
equations and the 4x4 Kalman algebra stacked along a leading tracker axis.
Where the scalar code skips a fit (dwells with non-positive or non-finite SNR
left out, fewer than three left, an ill-conditioned system) a mask leaves that
tracker's filter as it was.  Same inputs give the same outputs as n FitPolicy
instances, to float rounding (tests/test_fit_batch.py); one deliberate
difference: a system with non-finite positions or times is skipped here, where
the scalar code would fail or carry NaN on.

The training environment's `assisted` mode runs n of them; the live `rl`
policy runs one, so the dish and training compute the same thing.  The
settings, thresholds and initial state are a FitPolicy's, built from the same
keyword arguments, so they are declared once, in fit.py.
"""

from __future__ import annotations

import numpy as np

from agent_svc.policies.base import StepInput
from agent_svc.policies.fit import FitPolicy
from shared import beam, coords

MAX_CONDITION = 1e10  # fit_beam_centre's limit on the normal equations' condition number


def fit_beam_centres(xy, snr, t, t_ref, c0, velocity, beamwidth_deg, ln_noise_sd):
    """fit.fit_beam_centre for n trackers at once (ln_noise_sd: one, or (n,) each its own), each moving at its own velocity (n, 2), from its
    dwells' positions xy (n, m, 2), linear SNRs (n, m) and times (n, m): the centre (n, 2) at t_ref
    (n,), its covariance (n, 2, 2) and whether the fit exists (n,).  Where it does not (fewer than
    three usable dwells, an ill-conditioned system), the centre is c0 and the covariance the
    identity.  A non-positive or NaN SNR leaves a dwell out."""
    n = len(c0)
    k = beam.log_gain_curvature(beamwidth_deg)
    usable = (snr > 0) & np.isfinite(snr)
    p = xy - velocity[:, None] * (t - t_ref[:, None])[..., None]   # back along the motion to t_ref
    with np.errstate(invalid="ignore"):
        u, v = coords.local_offsets(c0[:, None, 0], c0[:, None, 1], p[..., 0], p[..., 1])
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
NIS_CAP = 50.0        # FitPolicy._adapt's cap on one step's NIS


def kf_transition(dt: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ConstantVelocityKF._transition for every tracker: F and Q (n, ..., 4, 4) for steps dt (n, ...)
    at white-acceleration densities q (n, ...)."""
    F = np.broadcast_to(np.eye(4), dt.shape + (4, 4)).copy()
    F[..., 0, 2] = F[..., 1, 3] = dt
    Q = np.zeros(dt.shape + (4, 4))
    Q[..., 0, 0] = Q[..., 1, 1] = dt ** 3 / 3 * q
    Q[..., 0, 2] = Q[..., 2, 0] = Q[..., 1, 3] = Q[..., 3, 1] = dt ** 2 / 2 * q
    Q[..., 2, 2] = Q[..., 3, 3] = dt * q
    return F, Q


def cap_jumps(z: np.ndarray, R: np.ndarray, c0: np.ndarray, max_jump_deg: float):
    """fit.cap_jump for every tracker: the fits z (n, 2) and covariances R (n, 2, 2) capped at
    max_jump_deg from c0 (n, 2), and the jump (n,) each fit asked for."""
    off = z - c0
    jump = np.hypot(off[:, 0], off[:, 1])
    far = jump > max_jump_deg
    scale = np.where(far, max_jump_deg / np.where(far, jump, 1.0), 1.0)
    z = np.where(far[:, None], c0 + off * scale[:, None], z)
    R = np.where(far[:, None, None], R + np.eye(2) * (jump ** 2)[:, None, None], R)
    return z, R, jump


class FitBatch:
    """n fit trackers stepping together; positions are mount X/Y (deg), times seconds."""

    def __init__(self, n: int, **fit_kwargs):
        self.n = n
        self.settings = FitPolicy(**fit_kwargs)
        # The initial state FitPolicy.reset gives (it depends on no argument but the start).
        self.settings.reset(0.0, 0.0, 0.0)
        self._P0 = self.settings.kf.P.copy()
        self._q0 = float(self.settings.kf.q)
        self._nis0 = float(self.settings.nis)
        self.s = np.zeros((n, 4))                    # X, Y, vX, vY per tracker
        self.P = np.broadcast_to(self._P0, (n, 4, 4)).copy()
        self.t = np.zeros(n)
        self.q = np.full(n, self._q0)
        self.nis = np.full(n, self._nis0)

    def reset(self, xy: np.ndarray, t: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start every tracker from X/Y (n, 2) at times t (n,), moving at velocity (n, 2) deg/s (0 without)."""
        self.s = np.zeros((self.n, 4))
        self.s[:, :2] = xy
        if velocity is not None:
            self.s[:, 2:] = velocity
        self.P = np.broadcast_to(self._P0, (self.n, 4, 4)).copy()
        self.t = np.array(t, dtype=float).reshape(self.n)
        self.q = np.full(self.n, self._q0)
        self.nis = np.full(self.n, self._nis0)

    def position_at(self, t: np.ndarray) -> np.ndarray:
        """Predicted X/Y (n, 2) at times t (n,)."""
        dt = np.asarray(t, dtype=float) - self.t
        return self.s[:, :2] + self.s[:, 2:] * dt[:, None]

    @property
    def velocity(self) -> np.ndarray:
        """The filters' X/Y rates (n, 2), deg/s."""
        return self.s[:, 2:].copy()

    def aim(self, scan_xy: np.ndarray, scan_snr: np.ndarray, scan_t: np.ndarray, t_aim: np.ndarray,
            beamwidth_deg: float, prev_xy: np.ndarray | None = None, prev_snr: np.ndarray | None = None,
            prev_t: np.ndarray | None = None) -> np.ndarray:
        """The aim X/Y (n, 2) for the coming dwells at t_aim (n,), from this step's m scan dwells
        (measured X/Y (n, m, 2), linear SNR (n, m), mid-times (n, m); three in the paper's protocol)
        and, where given, the previous aim's dwell (X/Y (n, 2), SNR (n,), time (n,); a NaN SNR
        leaves a tracker's out, as FitPolicy leaves out a missing one)."""
        xy, snr, t = np.asarray(scan_xy, dtype=float), np.asarray(scan_snr, dtype=float), np.asarray(scan_t, dtype=float)
        t_ref = t.mean(axis=1)
        if prev_snr is not None and self.settings.use_previous_aim:
            xy = np.concatenate([xy, np.asarray(prev_xy, dtype=float).reshape(self.n, 1, 2)], axis=1)
            snr = np.concatenate([snr, np.asarray(prev_snr, dtype=float).reshape(self.n, 1)], axis=1)
            t = np.concatenate([t, np.asarray(prev_t, dtype=float).reshape(self.n, 1)], axis=1)
        c0 = self.position_at(t_ref)
        z, R, ok = fit_beam_centres(xy, snr, t, t_ref, c0, self.s[:, 2:], beamwidth_deg, self.settings.ln_noise_sd)
        z, R, _ = cap_jumps(z, R, c0, self.settings.max_jump)
        d = self._update(z, R, t_ref, ok)
        if self.settings.adaptive:
            self._adapt(d * d, ok)
        return self.position_at(t_aim)

    def aim_step(self, step: StepInput) -> np.ndarray:
        """FitPolicy.aim of one tracker (n = 1) on a live step: the aim X/Y as (1, 2)."""
        scans = step.scans
        prev = step.previous_aim
        return self.aim(np.array([[(d.x_deg, d.y_deg) for d in scans]], dtype=float).reshape(1, -1, 2),
                        np.array([[d.snr_linear for d in scans]], dtype=float).reshape(1, -1),
                        np.array([[d.t for d in scans]], dtype=float).reshape(1, -1), np.array([step.t_aim]),
                        step.beamwidth_deg,
                        *((np.array([[prev.x_deg, prev.y_deg]]), np.array([prev.snr_linear]), np.array([prev.t]))
                          if prev is not None else ()))

    # --- the pieces of FitPolicy.aim, batched -----------------------------------------------
    def _update(self, z, R, t_ref, ok):
        """ConstantVelocityKF.update (with its predict_to) where ok; the Mahalanobis distance (n,)."""
        dt = t_ref - self.t
        F, Q = kf_transition(dt, np.where(dt > 0, self.q, 0.0))       # no process noise backwards
        s = np.einsum("nij,nj->ni", F, self.s)
        P = F @ self.P @ F.transpose(0, 2, 1) + Q
        innov = z - s[:, :2]
        S = P[:, :2, :2] + R
        K = P[:, :, :2] @ np.linalg.inv(S)
        s = s + np.einsum("nij,nj->ni", K, innov)
        IKH = np.broadcast_to(np.eye(4), (self.n, 4, 4)).copy()
        IKH[:, :, :2] -= K
        P = IKH @ P
        d = np.sqrt(np.einsum("ni,ni->n", innov, np.linalg.solve(S, innov[..., None])[..., 0]))
        self.s = np.where(ok[:, None], s, self.s)
        self.P = np.where(ok[:, None, None], P, self.P)
        self.t = np.where(ok, t_ref, self.t)
        return d

    def _adapt(self, nis, ok):
        """FitPolicy._adapt where a fit was folded in."""
        st = self.settings
        nis = np.where(ok, 0.9 * self.nis + 0.1 * np.minimum(nis, NIS_CAP), self.nis)
        lo, hi = st.q_range
        q = np.where(nis > st.nis_high, np.minimum(self.q * st.q_step, hi),
                     np.where(nis < st.nis_low, np.maximum(self.q / st.q_step, lo), self.q))
        self.q = np.where(ok, q, self.q)
        self.nis = nis
