"""Constant-velocity Kalman filters on mount X/Y (or an offset), white-acceleration process noise,
n of them stepping together along a leading axis: the filter under `fit` and `conscan`.

State per filter: X, Y, vX, vY (deg, deg/s), its covariance, its time and its process-noise
density q (deg^2/s^3).  Every operation takes a mask (n,) of the filters it applies to; the
others are left exactly as they were, so a batch can hold trackers that skip a step.
"""

from __future__ import annotations

import numpy as np

_H = np.zeros((2, 4))  # the measurement picks the position: K H is K in the first two columns
_H[0, 0] = _H[1, 1] = 1.0


def kf_transition(dt: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F and Q (n, ..., 4, 4) for steps dt (n, ...) at white-acceleration densities q (n, ...)."""
    F = np.broadcast_to(np.eye(4), dt.shape + (4, 4)).copy()
    F[..., 0, 2] = F[..., 1, 3] = dt
    Q = np.zeros(dt.shape + (4, 4))
    Q[..., 0, 0] = Q[..., 1, 1] = dt ** 3 / 3 * q
    Q[..., 0, 2] = Q[..., 2, 0] = Q[..., 1, 3] = Q[..., 3, 1] = dt ** 2 / 2 * q
    Q[..., 2, 2] = Q[..., 3, 3] = dt * q
    return F, Q


def sandwich(F: np.ndarray, P: np.ndarray) -> np.ndarray:
    """F P F^T over the leading axes."""
    return F @ P @ np.swapaxes(F, -1, -2)


def initial_covariance(pos_sd: float, vel_sd: float) -> np.ndarray:
    return np.diag([pos_sd ** 2, pos_sd ** 2, vel_sd ** 2, vel_sd ** 2])


class ConstantVelocityFilters:
    """n filters: s (n, 4), P (n, 4, 4), t (n,), q (n,)."""

    def __init__(self, n: int):
        self.n = n
        self.s = np.zeros((n, 4))
        self.P = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        self.t = np.zeros(n)
        self.q = np.zeros(n)

    def reset(self, s: np.ndarray, P: np.ndarray, t: np.ndarray, q: np.ndarray, which: np.ndarray) -> None:
        """Start the filters in `which` (n,) bool from states s (n, 4), covariances P (n, 4, 4), at
        times t (n,) with densities q (n,)."""
        self.s[which] = s[which]
        self.P[which] = P[which]
        self.t[which] = t[which]
        self.q[which] = q[which]

    def position_at(self, t: np.ndarray) -> np.ndarray:
        """Predicted X/Y (n, 2) at times t (n,)."""
        return self.s[:, :2] + self.s[:, 2:] * (np.asarray(t, dtype=float) - self.t)[:, None]

    def predict_to(self, t: np.ndarray, mask: np.ndarray) -> None:
        """Move the masked filters to times t (n,): no process noise backwards, nothing for dt = 0."""
        dt = t - self.t
        move = mask & (dt != 0)
        dt = np.where(move, dt, 0.0)
        F, Q = kf_transition(dt, self.q)
        s = np.einsum("nij,nj->ni", F, self.s)
        P = sandwich(F, self.P) + np.where((dt > 0)[:, None, None], Q, 0.0)
        self.s = np.where(move[:, None], s, self.s)
        self.P = np.where(move[:, None, None], P, self.P)
        self.t = np.where(move, t, self.t)

    def update(self, z: np.ndarray, R: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Fold position measurements z (n, 2) of covariance R (n, 2, 2) into the masked filters at
        their own times; the Mahalanobis distance (n,) of each (NaN outside the mask)."""
        innov = z - self.s[:, :2]
        S = np.where(mask[:, None, None], self.P[:, :2, :2] + R, np.eye(2))
        K = self.P[:, :, :2] @ np.linalg.inv(S)
        s = self.s + np.einsum("nij,nj->ni", K, innov)
        P = (np.eye(4) - K @ _H) @ self.P
        d = np.sqrt(np.einsum("ni,ni->n", innov, np.linalg.solve(S, innov[..., None])[..., 0]))
        self.s = np.where(mask[:, None], s, self.s)
        self.P = np.where(mask[:, None, None], P, self.P)
        return np.where(mask, d, np.nan)
