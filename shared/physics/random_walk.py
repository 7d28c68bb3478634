"""The random walk's physics, one step of it, for the simulator's targets (shared/physics/targets.py, on a
1 s grid) and the training environment's (trainer_svc/env.py, at each dwell, for n dishes).

The velocity is an Ornstein-Uhlenbeck process, exactly discretised: v' = a v + sqrt(1 - a^2)
sigma N(0, 1), a = exp(-dt / tau), stationary sd sigma, capped at the walk's top speed.  Beyond
its bound (per axis) the velocity relaxes towards heading back in, at half the top speed, over
at most a minute (no instant reversal: a reflection would be an unphysical kink), so the walk
stays where the mount can reach.  Every function takes floats or arrays of any shape: the
simulator's walk is a sequence over time, one axis at a time in plain floats (about twenty times
faster than numpy on scalars), the environment's is n dishes at once.
"""

from __future__ import annotations

import math

import numpy as np

HOME_TAU_MAX_S = 60.0  # heading home takes about a minute at most
HOME_SPEED = 0.5       # of the top speed


def coefficients(dt, tau_s):
    """(a, a_home, kick_sd): the velocity's memory over dt within the bound and beyond it, and the
    kick's sd per unit sigma."""
    a = np.exp(-np.asarray(dt, dtype=float) / tau_s)
    a_home = np.exp(-np.asarray(dt, dtype=float) / np.minimum(tau_s, HOME_TAU_MAX_S))
    return a, a_home, np.sqrt(1 - a * a)


def step(p, v, kick, a, a_home, dt, max_speed, bound):
    """Position and velocity after one step of dt, from p and v, with the velocity's kick
    (sigma kick_sd N(0, 1)) and coefficients() for that dt."""
    home = -_sign(p) * (HOME_SPEED * max_speed)
    v = _pick(abs(p) > bound, a_home * v + (1 - a_home) * home + kick, a * v + kick)
    v = _clip(v, -max_speed, max_speed)
    return p + v * dt, v


def _pick(cond, x, y):
    return np.where(cond, x, y) if isinstance(cond, np.ndarray) else (x if cond else y)


def _sign(x):
    return np.sign(x) if isinstance(x, np.ndarray) else math.copysign(1.0, x)  # (|x| > bound > 0 where used)


def _clip(x, lo, hi):
    return np.clip(x, lo, hi) if isinstance(x, np.ndarray) else min(max(x, lo), hi)
