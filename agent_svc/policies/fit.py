"""`fit`: a log-domain least-squares fit of the Gaussian beam to the step's dwells,
smoothed by a constant-velocity Kalman filter that predicts to the next aim time.

For a circular Gaussian beam, ln S_i = A - k |p_i - c|^2 with k = 4 ln2 / BW^2,
which is linear in (A - k|c|^2, c):

    ln S_i + k |p_i|^2 = a + 2k p_i . c

so the three scan dwells and the previous aim dwell give a 4 x 3 least-squares
problem.  Positions are local sky offsets (u, v) around the predicted target
(shared.coords.local_offsets) so the beam is circular in them, and each dwell
is moved back along the predicted velocity to one reference time, because the
target moves between the dwells.  The noise of ln S is the paper's U(0.95, 1)
factor, sd ~ 0.0148; the covariance of c follows from it.
"""

from __future__ import annotations

import math

import numpy as np

from agent_svc.policies.base import Dwell, ScanPlan, StepInput
from agent_svc.policies.kalman import ConstantVelocityKF
from shared import beam, coords
from shared.noise import measuring_ln_sd



def ln_noise_sd(snr_acc: float) -> float:
    """sd of ln U(snr_acc, 1), the paper's measuring factor (0.0148 at 0.95); floored for snr_acc = 1."""
    return max(measuring_ln_sd(snr_acc), 1e-3)


LN_NOISE_SD = ln_noise_sd(0.95)


def fit_beam_centre(dwells: list[Dwell], x0: float, y0: float, t_ref: float,
                    velocity: tuple[float, float], beamwidth_deg: float,
                    ln_noise_sd: float = LN_NOISE_SD) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre (X/Y) at t_ref and its 2x2 covariance, or None if the dwells cannot pin it down."""
    k = beam.log_gain_curvature(beamwidth_deg)
    rows, rhs = [], []
    for d in dwells:
        if d.snr_linear <= 0 or not math.isfinite(d.snr_linear):
            continue
        # Where this dwell sits relative to the target's motion, at the reference time.
        px = d.x_deg - velocity[0] * (d.t - t_ref)
        py = d.y_deg - velocity[1] * (d.t - t_ref)
        u, v = coords.local_offsets(x0, y0, px, py)
        rows.append([1.0, 2 * k * u, 2 * k * v])
        rhs.append(math.log(d.snr_linear) + k * (u * u + v * v))
    if len(rows) < 3:
        return None
    A = np.asarray(rows)
    b = np.asarray(rhs)
    AtA = A.T @ A
    if np.linalg.cond(AtA) > 1e10:
        return None
    sol = np.linalg.solve(AtA, A.T @ b)
    cov_uv = np.linalg.inv(AtA)[1:, 1:] * ln_noise_sd**2
    cx, cy = coords.from_local_offsets(x0, y0, sol[1], sol[2])
    scale = np.diag([1.0, 1.0 / math.cos(math.radians(x0))])
    return np.array([cx, cy]), scale @ cov_uv @ scale


def cap_jump(z: np.ndarray, R: np.ndarray, x0: float, y0: float, max_jump_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A fit far outside the scan circle is an extrapolation: trust it only so far from (x0, y0)."""
    jump = math.hypot(*(z - (x0, y0)))
    if jump > max_jump_deg:
        z = np.array([x0, y0]) + (z - (x0, y0)) * (max_jump_deg / jump)
        R = R + np.eye(2) * jump**2
    return z, R


class FitPolicy:
    name = "fit"
    needs_ephemeris = False

    def __init__(self, scan_radius_deg: float = 1.0, accel_psd: float = 1e-8, initial_sd_deg: float = 0.5,
                 max_jump_deg: float = 1.0, use_previous_aim: bool = True, adaptive: bool = True,
                 accel_psd_range: tuple[float, float] = (1e-10, 1e-5), ln_noise_sd: float = LN_NOISE_SD):
        self.radius = self.max_scan_radius_deg = scan_radius_deg
        self.accel_psd = accel_psd
        self.initial_sd = initial_sd_deg
        self.max_jump = max_jump_deg
        self.use_previous_aim = use_previous_aim
        self.adaptive = adaptive
        self.q_range = accel_psd_range
        self.nis = 2.0
        self.ln_noise_sd = ln_noise_sd
        self.kf: ConstantVelocityKF | None = None

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        self.kf = ConstantVelocityKF(x_deg, y_deg, t, self.initial_sd, 0.02, self.accel_psd, velocity)
        self.nis = 2.0

    def scan_plan(self, t_scan):
        x, y = self.kf.position_at(t_scan)
        return ScanPlan(x, y, self.radius)

    def aim(self, step: StepInput):
        kf = self.kf
        dwells = list(step.scans) + ([step.previous_aim] if step.previous_aim and self.use_previous_aim else [])
        t_ref = float(np.mean([d.t for d in step.scans]))
        x0, y0 = kf.position_at(t_ref)
        fit = fit_beam_centre(dwells, x0, y0, t_ref, kf.velocity, step.beamwidth_deg, self.ln_noise_sd)
        if fit is not None:
            z, R = cap_jump(*fit, x0, y0, self.max_jump)
            d = kf.update(z, R, t_ref)
            if self.adaptive:
                self._adapt(d * d)
        return kf.position_at(step.t_aim)

    def _adapt(self, nis: float) -> None:
        """Fit the process noise to the target: a consistent filter's normalised innovation
        squared averages 2 (two dimensions); persistently more means the target manoeuvres
        more than the filter allows for, less means it is smoother."""
        self.nis = 0.9 * self.nis + 0.1 * min(nis, 50.0)
        if self.nis > self.nis_high:
            self.kf.q = min(self.kf.q * self.q_step, self.q_range[1])
        elif self.nis < self.nis_low:
            self.kf.q = max(self.kf.q / self.q_step, self.q_range[0])

    nis_high, nis_low, q_step = 2.6, 1.6, 1.15

    def estimate(self):
        return self.kf.position_at(self.kf.t) if self.kf else (0.0, 0.0)
