"""What `rl` sees and decides on top of the conscan tracker: the env mode "scheduled".

The conscan tracker (agent_svc/policies/conscan.py) estimates; the network schedules its
measurements.  Each step, before the scan, it sees the tracker's state and the comparison conscan
is about to make (the best scan radius against not scanning at all, with their costs), and its
action scales the two sides of it:

    a[0] in [-1, 1]: the scan radius is conscan's times radius_scale_max ** a[0] (within conscan's grid);
    a[1] in [-1, 1]: the no-scan option's cost is conscan's divided by skip_scale_max ** a[1], so a
                     positive a[1] skips more readily (never more than conscan's max_skips in a row,
                     and only where there is an ephemeris to skip on).

An action of zero is conscan itself, so training starts from the classical tracker and can only
learn where the signal says its fixed exchange rate (aim_weight, skip_factor) is wrong: at another
SNR, while acquiring, after an alarm, on a walk.  The training environment
(trainer_svc/schedule_env.py) and the live policy (agent_svc/policies/rl.py, ScheduledRLPolicy) run
the same ConscanBatch and call the same `features` and `decode`, so the dish computes what training
saw.  Every feature is in units of the beam or of the tracker's own settings, so a model trained on
a 2 deg beam reads a narrow beam's state the same way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping

import numpy as np

FEATURE_NAMES = (
    "known_rate", "may_skip", "skips", "unmeasured_sd", "skip_vs_scan", "best_radius", "nis_above",
    "process_noise", "alarmed", "jumped", "reacquired", "fitted", "level_drop", "peak_level", "speed", "steps",
)
ACQUIRE_STEPS = 32  # the steps feature saturates here: acquisition is over by then


@dataclass(frozen=True)
class FeatureSpace:
    """The observation's size and bounds (what gymnasium's Box and load_policy's shape check need)."""

    size: int

    @property
    def low(self) -> np.ndarray:
        return np.full(self.size, -2.0, dtype=np.float32)

    @property
    def high(self) -> np.ndarray:
        return np.full(self.size, 2.0, dtype=np.float32)


def _number(name: str, value: Any, lo: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= lo:
        raise ValueError(f"{name} must be a finite number above {lo}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ScheduleCodec:
    """The scheduled mode's action scale; its observation is FEATURE_NAMES."""

    mode: ClassVar[str] = "scheduled"
    action_size: ClassVar[int] = 2
    radius_scale_max: float = 2.0
    skip_scale_max: float = 10.0
    # The tracker counts the receiver estimator's noise (ConscanSettings.samples_per_dwell): a card
    # written before it did has not (False, LEGACY_RECEIVER_NOISE), and its tracker runs as it learned.
    receiver_noise: bool = True

    def __post_init__(self) -> None:
        for name in ("radius_scale_max", "skip_scale_max"):
            object.__setattr__(self, name, _number(name, getattr(self, name), 1.0))
        if not isinstance(self.receiver_noise, bool):
            raise ValueError(f"receiver_noise must be true or false, got {self.receiver_noise!r}")

    @property
    def builder(self) -> FeatureSpace:
        return FeatureSpace(len(FEATURE_NAMES))

    def scaled(self, k: float) -> "ScheduleCodec":
        """The same codec for a beam k times as wide: every feature is in the beam's units already."""
        _number("beam scale", k, 0.0)
        return self

    def decode(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actions (n, 2) in [-1, 1] (clipped to it): (radius_scale, skip_scale) for ConscanBatch.scan_plan."""
        a = np.clip(np.asarray(action, dtype=float).reshape(-1, self.action_size), -1.0, 1.0)
        a = np.where(np.isfinite(a), a, 0.0)
        return self.radius_scale_max ** a[:, 0], self.skip_scale_max ** -a[:, 1]

    def features(self, batch, costs: tuple, steps: np.ndarray, beamwidth_deg: float) -> np.ndarray:
        """The observation (n, size) float32 of trackers about to plan their scans, from the comparison
        they are about to make (costs: batch.scan_costs(t_scan), which scan_plan then takes as it is),
        after `steps` (n,) steps of their sessions."""
        st = batch.settings
        r_best, scan_cost, skip_cost, may_skip, unmeasured = costs
        with np.errstate(invalid="ignore", divide="ignore"):
            sd = np.sqrt(np.maximum(unmeasured, 1e-30)) / beamwidth_deg
            ratio = np.log10(np.maximum(skip_cost, 1e-30) / np.maximum(scan_cost, 1e-30))
            drop = (batch.aim_ln - batch.peak_ln) / np.sqrt(st.ln_variance(batch.aim_ln))
        speed = np.hypot(*(batch.eph_v + batch.kf.s[:, 2:]).T) / (0.025 * beamwidth_deg)
        f = np.stack([
            batch.known_rate,
            may_skip,
            batch.skips / max(st.max_skips, 1),
            (np.log10(sd) + 3.0) / 1.5,
            ratio / 3.0,
            r_best / st.scan_radius_deg,
            2.0 * (batch.above - 0.5),
            (np.log10(np.maximum(batch.kf.q, 1e-30)) + 10.0) / 4.0,
            batch.alarmed, batch.jumped, batch.reacquired, batch.fitted,
            drop / 4.0,
            batch.peak_ln / 8.0,        # ln SNR of 8 is 35 dB
            speed,
            np.minimum(np.asarray(steps, dtype=float), ACQUIRE_STEPS) / ACQUIRE_STEPS,
        ], axis=-1).astype(float)
        f = np.where(np.isfinite(f), f, 0.0)  # a level not seen yet, a cost that cannot be had
        return np.clip(f, -2.0, 2.0).astype(np.float32)


SCHEDULED = ScheduleCodec()
LEGACY_RECEIVER_NOISE = False  # what every scheduled card without receiver_noise was trained with


def schedule_codec_from_env(env: Mapping[str, Any]) -> ScheduleCodec:
    """The codec of an env config (EnvConfig's fields, a card's "env") in the scheduled mode."""
    if not isinstance(env, Mapping):
        raise ValueError(f"an env config is a mapping of its fields, got {type(env).__name__}")
    if env.get("mode") != ScheduleCodec.mode:
        raise ValueError(f"env mode {env.get('mode')!r} where {ScheduleCodec.mode!r} is needed")
    fields = {f.name: env[f.name] for f in dataclasses.fields(ScheduleCodec) if f.name in env}
    fields.setdefault("receiver_noise", LEGACY_RECEIVER_NOISE)  # an env config has it; an older card does not
    return ScheduleCodec(**fields)


def conscan_settings(env: Mapping[str, Any]):
    """The conscan tracker's settings for an env config: its widest scan and its beam, and the noise
    its model assumes, the measuring accuracy and, where the codec counts it, the receiver's samples
    per dwell (as make_policy sets up `conscan` for a scenario)."""
    from agent_svc.policies.conscan import ConscanSettings
    from agent_svc.policies.fit import ln_noise_sd

    sim = env.get("sim", {}) or {}
    receiver = env.get("receiver", {}) or {}
    counted = schedule_codec_from_env(env).receiver_noise
    return ConscanSettings(scan_radius_deg=float(env.get("max_radius_deg", 1.0)),
                           beamwidth_deg=float(sim.get("beamwidth_deg", 2.0)),
                           ln_noise_sd=ln_noise_sd(float(sim.get("snr_acc", 0.95))),
                           samples_per_dwell=int(receiver.get("samples_per_dwell", 2048)) if counted else None)
