"""What a learned policy sees: the observation builders, which shared/codec.py sets to each
protocol's scale for the live agent and the training environment alike.

The paper's observation (section 2.3) has 13 values per step:

    scan points' measured positions (3 x 2), relative to the scan centre and in
        units of the largest scan radius, as gnomonic sky offsets (u along X, v along Y)
    their signal levels (3), linear SNR normalised by the session's running
        minimum and maximum (1 = strongest seen, 0 = the weakest)
    the previous aim displacement (2), in units of the largest step
    the signal level at the previous aim point (1)
    the scan radius factor of the last scan (1)

The scan centre is the previous aim point, so the "previous aim point" is given
as the move that led there.  Offsets on the sky rather than raw X/Y make a
learned policy independent of where the source is: at large X a step in Y is
worth only cos(X) degrees.  Everything is batched: arrays carry a leading
environment axis (size 1 live).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_OBS_SIZE = 13
POSITION_BOUND = 2.0  # positions are offsets in units of the largest radius or step: |value| <~ 1.1
SCAN_ANGLES_DEG = (90.0, 210.0, 330.0)  # three points at 120 deg on the scan circle


def scan_offsets_uv(radius_deg) -> np.ndarray:
    """Sky offsets (u, v) of the three scan points for radius r: shape (..., 3, 2)."""
    r = np.asarray(radius_deg, dtype=float)[..., None]
    a = np.radians(SCAN_ANGLES_DEG)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


SIGNAL_FLOORS = ("noise", "seen")


class SignalNormaliser:
    """Linear SNR in [0, 1] per environment, 1.0 the strongest seen so far in the session (paper
    section 2.1).  What 0.0 is, is the floor:

        noise: the noise level, a linear SNR of 0 (the paper's "0.0 = noise level"): a level is its
               fraction of the strongest seen;
        seen:  the weakest level seen so far (the models trained before the floor was a setting).

    With `seen` a session's first steps see only levels near the beam's peak, so their differences
    are stretched over [0, 1] until a weak one widens the range: a network trained on it reacts to a
    scan's asymmetry twice as strongly at the start as later, and the paper's agent swung by up to
    0.3 deg over its first steps on M33 before settling (max error 0.33 deg, 0.06 deg after step 20).
    """

    def __init__(self, n: int = 1, floor: str = "noise"):
        if floor not in SIGNAL_FLOORS:
            raise ValueError(f"signal floor must be one of {', '.join(SIGNAL_FLOORS)}, got {floor!r}")
        self.floor = floor
        self.lo = np.full(n, np.inf)
        self.hi = np.full(n, -np.inf)

    def reset(self, mask: np.ndarray | None = None) -> None:
        m = slice(None) if mask is None else mask
        self.lo[m] = np.inf
        self.hi[m] = -np.inf

    def with_floor(self, floor: str) -> "SignalNormaliser":
        """The same session's range seen so far, normalised to another floor (a model swapped in)."""
        other = SignalNormaliser(len(self.lo), floor)
        other.lo, other.hi = self.lo.copy(), self.hi.copy()
        return other

    def update(self, snr_linear: np.ndarray) -> None:
        s = np.asarray(snr_linear, dtype=float).reshape(len(self.lo), -1)
        self.lo = np.minimum(self.lo, s.min(axis=1))
        self.hi = np.maximum(self.hi, s.max(axis=1))

    def __call__(self, snr_linear: np.ndarray) -> np.ndarray:
        s = np.asarray(snr_linear, dtype=float)
        shape = (len(self.lo),) + (1,) * (s.ndim - 1)
        hi = self.hi.reshape(shape)
        lo = np.zeros_like(hi) if self.floor == "noise" else self.lo.reshape(shape)
        span = np.where(hi > lo, hi - lo, 1.0)
        return np.clip(np.where(hi > lo, (s - lo) / span, 1.0), 0.0, 1.0)


@dataclass(frozen=True)
class ObservationBuilder:
    """Builds the 13-value observation of a batch of steps, at a codec's scale (shared/codec.py)."""

    max_radius_deg: float
    max_step_deg: float
    size: int = PAPER_OBS_SIZE

    def build(self, scan_uv_deg: np.ndarray, scan_level: np.ndarray, prev_step_uv_deg: np.ndarray,
              prev_aim_level: np.ndarray, radius_factor: np.ndarray) -> np.ndarray:
        """scan_uv_deg (n, 3, 2) offsets of the measured scan points from the scan centre;
        scan_level (n, 3) and prev_aim_level (n,) normalised signals; prev_step_uv_deg (n, 2);
        radius_factor (n,).  Returns float32 (n, 13)."""
        n = scan_uv_deg.shape[0]
        obs = np.empty((n, self.size), dtype=np.float32)
        obs[:, 0:6] = np.asarray(scan_uv_deg).reshape(n, 6) / self.max_radius_deg
        obs[:, 6:9] = scan_level
        obs[:, 9:11] = np.asarray(prev_step_uv_deg) / self.max_step_deg
        obs[:, 11] = prev_aim_level
        obs[:, 12] = radius_factor
        return np.clip(obs, self.low, self.high)

    @property
    def low(self) -> np.ndarray:
        lo = np.full(self.size, -POSITION_BOUND, dtype=np.float32)
        lo[6:9] = 0.0
        lo[11:13] = 0.0
        return lo

    @property
    def high(self) -> np.ndarray:
        hi = np.full(self.size, POSITION_BOUND, dtype=np.float32)
        hi[6:9] = 1.0
        hi[11:13] = 1.0
        return hi


@dataclass(frozen=True)
class AssistedObservationBuilder(ObservationBuilder):
    """`rl`'s observation: the paper's 13 values plus what the fit tracker predicts, so the network
    learns a correction to a good estimate rather than the estimate itself:

        the Kalman filter's predicted target at the coming aim time (2), as sky offsets from the
            scan centre in units of the largest step
        its velocity (2), sky offsets per step of `step_s`, in units of the largest step
    """

    size: int = PAPER_OBS_SIZE + 4
    step_s: float = 14.0

    def build_assisted(self, scan_uv_deg, scan_level, prev_step_uv_deg, prev_aim_level, radius_factor,
                       pred_uv_deg: np.ndarray, vel_uv_deg_s: np.ndarray) -> np.ndarray:
        n = scan_uv_deg.shape[0]
        # The paper's 13 values at the same scale (this builder's size and bounds are the 17 values').
        base = ObservationBuilder(self.max_radius_deg, self.max_step_deg).build(
            scan_uv_deg, scan_level, prev_step_uv_deg, prev_aim_level, radius_factor)
        extra = np.concatenate([np.asarray(pred_uv_deg).reshape(n, 2) / self.max_step_deg,
                                np.asarray(vel_uv_deg_s).reshape(n, 2) * self.step_s / self.max_step_deg], axis=1)
        return np.clip(np.concatenate([base, extra.astype(np.float32)], axis=1), self.low, self.high)
