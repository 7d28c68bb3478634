"""A constant-velocity Kalman filter on mount X/Y, with white-acceleration process noise."""

from __future__ import annotations

import numpy as np


class ConstantVelocityKF:
    def __init__(self, x: float, y: float, t: float, pos_sd: float, vel_sd: float, accel_psd: float,
                 velocity: tuple[float, float] = (0.0, 0.0)):
        self.s = np.array([x, y, velocity[0], velocity[1]])
        self.P = np.diag([pos_sd**2, pos_sd**2, vel_sd**2, vel_sd**2])
        self.t = t
        self.q = accel_psd  # deg^2 / s^3

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.q
        Q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = Q1
        Q[np.ix_([1, 3], [1, 3])] = Q1
        return F, Q

    def predict_to(self, t: float) -> None:
        dt = t - self.t
        if dt == 0:
            return
        F, Q = self._transition(dt)
        self.s = F @ self.s
        self.P = F @ self.P @ F.T + (Q if dt > 0 else 0)
        self.t = t

    def position_at(self, t: float) -> tuple[float, float]:
        dt = t - self.t
        return float(self.s[0] + self.s[2] * dt), float(self.s[1] + self.s[3] * dt)

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.s[2]), float(self.s[3])

    def update(self, z: np.ndarray, R: np.ndarray, t: float) -> float:
        """Fold in a position measurement z (X/Y) taken at time t; returns its Mahalanobis distance."""
        self.predict_to(t)
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        innov = np.asarray(z, dtype=float) - H @ self.s
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.s = self.s + K @ innov
        self.P = (np.eye(4) - K @ H) @ self.P
        return float(np.sqrt(innov @ np.linalg.solve(S, innov)))
