"""What a learned policy's action and observation mean: one codec per protocol, for training and the dish.

A codec decodes the network's action (n, 3) in [-1, 1] into the next aim and scan radius, and
encodes a step's measurements into the observation the network sees (shared/physics/observation.py's
builders, at the codec's own scale).  Arrays carry a leading environment axis: the training
environment (trainer_svc/env.py) steps n dishes, the live agent (agent_svc/policies/rl.py) one.
Both go through the codec, so a model acts on the dish as it learned to.  A model's card keeps
the env config it was trained with; its codec fields rebuild the codec (from_card).

    paper (`rl-paper`, the paper's section 2.3): the action's (u, v) moves the aim from the
        previous aim, in sky offsets, by up to max_step_deg per axis; (a + 1) / 2 of its third
        value is the next radius factor, in [min_radius_factor, 1], of max_radius_deg.
    assisted (`rl` on fit, models/rl-fit): the fit tracker's prediction for the coming aim is the
        base and (u, v) corrects it by up to residual_deg; the radius factor places the radius in
        radius_range_deg.
    scheduled (`rl`, the shipped model): the conscan tracker estimates and the action (n, 2) scales
        its own plan (ScheduleCodec).

Every mode's codec is in CODECS; a card of any mode rebuilds its codec there (codec_from_env).

The action scale's defaults are declared here, once (EnvConfig's fields take theirs from here).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated, Any, ClassVar, Literal, NamedTuple

import numpy as np
from msgspec import Meta

from shared.fields import check_fields, positive, real
from shared.physics import coords
from shared.physics.observation import SIGNAL_FLOORS, AssistedObservationBuilder, ObservationBuilder, SignalNormaliser


def _beam_scale(k: Any) -> float:
    if isinstance(k, bool) or not isinstance(k, numbers.Real) or not (math.isfinite(k) and k > 0):
        raise ValueError(f"beam scale must be positive, got {k!r}")
    return float(k)


class Decoded(NamedTuple):
    """Actions decoded, per environment."""

    aim: np.ndarray            # (n, 2) the new aim X/Y
    prev_step_uv: np.ndarray   # (n, 2) sky offsets from the previous aim to the new one
    radius_factor: np.ndarray  # (n,) of the next scan
    radius_deg: np.ndarray     # (n,) of the next scan


Above1 = Annotated[float, Meta(gt=1.0, le=1e6)]  # a scale's largest factor
REWARDS = ("eq4", "linear", "signal")  # what a training env may reward (trainer_svc/env.py reward_of)


@dataclass(frozen=True)
class Codec(ABC):
    """What every mode's codec declares: its name, its action's size, the rewards its env trains with
    (the first its default), the observation's builder, its scale, and what a card written before a
    field existed had (LEGACY: the field's value for a card that names none)."""

    mode: ClassVar[str]
    action_size: ClassVar[int]
    rewards: ClassVar[tuple[str, ...]] = REWARDS
    LEGACY: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    @abstractmethod
    def builder(self):
        """The observation builder at this codec's scale (its size, low and high)."""

    @abstractmethod
    def scaled(self, k: float) -> "Codec":
        """The same codec for a beam k times as wide as the one the model was trained on: every angle
        of the action and of the observation in units k times as large, so the network sees the
        dimensionless scan it learned (a Gaussian beam looks the same in units of its width)."""


@dataclass(frozen=True)
class AimCodec(Codec):
    """What the two protocols whose action moves the aim share: the radius factor's floor, decoding,
    and the scan's part of the observation."""

    action_size: ClassVar[int] = 3
    initial_radius_factor: ClassVar[float]  # the first scan's, before any action
    LEGACY: ClassVar[dict[str, Any]] = {"signal_floor": "seen"}  # every card without a signal_floor had it
    min_radius_factor: real(0.0, 1.0) = 0.05
    # What a normalised level of 0 is (shared/physics/observation.py SignalNormaliser): the noise level, or,
    # for a card written before this was a setting, the weakest level seen (LEGACY).
    signal_floor: Literal[SIGNAL_FLOORS] = "noise"

    def normaliser(self, n: int = 1) -> SignalNormaliser:
        """A session's signal normaliser for n dishes, at this codec's floor."""
        return SignalNormaliser(n, self.signal_floor)

    @property
    @abstractmethod
    def largest_radius_deg(self) -> float:
        """The widest scan it may ask for (radius factor 1)."""

    @abstractmethod
    def radius_deg(self, factor):
        """The scan radius (deg) of radius factors (a float or an array)."""

    @abstractmethod
    def _base(self, prev_aim: np.ndarray, pred: np.ndarray | None) -> tuple[np.ndarray, float]:
        """What the action's (u, v) displaces, and by how much at most (deg)."""

    @abstractmethod
    def _build(self, inputs: tuple, centre: np.ndarray, pred: np.ndarray | None,
               velocity: np.ndarray | None) -> np.ndarray:
        """The observation from the scan's inputs (and the fit tracker's)."""

    def decode(self, action: np.ndarray, prev_aim: np.ndarray, pred: np.ndarray | None = None,
               clamp: Callable[[np.ndarray], np.ndarray] | None = None) -> Decoded:
        """Actions (n, 3) in [-1, 1] (clipped to it) from the previous aims X/Y (n, 2) and, assisted,
        the fit tracker's predictions X/Y (n, 2).  clamp limits the new aims before the move to them
        is measured: the training env's mount limits (the live session clamps the aim afterwards)."""
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        prev = np.asarray(prev_aim, dtype=float)
        base, scale = self._base(prev, pred)
        duv = a[:, :2] * scale
        aim = np.stack(coords.from_local_offsets(base[:, 0], base[:, 1], duv[:, 0], duv[:, 1]), -1)
        if clamp is not None:
            aim = clamp(aim)
        prev_step_uv = np.stack(coords.local_offsets(prev[:, 0], prev[:, 1], aim[:, 0], aim[:, 1]), -1)
        factor = np.clip((a[:, 2] + 1.0) / 2.0, self.min_radius_factor, 1.0)
        return Decoded(aim, prev_step_uv, factor, self.radius_deg(factor))

    def encode(self, centre: np.ndarray, scan_xy: np.ndarray, levels: np.ndarray, prev_level: np.ndarray,
               norm: SignalNormaliser, prev_step_uv: np.ndarray, radius_factor: np.ndarray,
               pred: np.ndarray | None = None, velocity: np.ndarray | None = None) -> np.ndarray:
        """The float32 observation (n, builder.size) of one step: the scan centre X/Y (n, 2) (the
        previous aim), the scan points' measured X/Y (n, 3, 2), their linear SNR (n, 3) and the
        previous aim's (n,), raw (norm, the session's SignalNormaliser, takes them in here), the last
        move prev_step_uv (n, 2) and the radius factor (n,) as decoded; assisted, also the fit
        tracker's prediction X/Y (n, 2) for the coming aim and its Kalman velocity (n, 2) in X/Y deg/s."""
        c = np.asarray(centre, dtype=float)
        xy = np.asarray(scan_xy, dtype=float)
        prev_level = np.asarray(prev_level, dtype=float)
        # The one order the models were trained with: the scan's levels, then the previous aim's.
        norm.update(levels)
        norm.update(prev_level[:, None])
        scan_uv = np.stack(coords.local_offsets(c[:, None, 0], c[:, None, 1], xy[..., 0], xy[..., 1]), -1)
        return self._build((scan_uv, norm(levels), prev_step_uv, norm(prev_level), radius_factor), c, pred, velocity)


@dataclass(frozen=True)
class PaperCodec(AimCodec):
    """`rl-paper`: the paper's protocol; its observation is in units of the largest radius and step."""

    mode: ClassVar[str] = "paper"
    initial_radius_factor: ClassVar[float] = 1.0
    max_radius_deg: positive() = 1.0
    max_step_deg: positive() = 1.0

    @cached_property
    def builder(self) -> ObservationBuilder:
        return ObservationBuilder(max_radius_deg=self.max_radius_deg, max_step_deg=self.max_step_deg)

    @property
    def largest_radius_deg(self) -> float:
        return self.max_radius_deg

    def radius_deg(self, factor):
        return self.max_radius_deg * factor

    def scaled(self, k: float) -> "PaperCodec":
        k = _beam_scale(k)
        return dataclasses.replace(self, max_radius_deg=self.max_radius_deg * k, max_step_deg=self.max_step_deg * k)

    def _base(self, prev_aim, pred):
        return prev_aim, self.max_step_deg

    def _build(self, inputs, centre, pred, velocity):
        return self.builder.build(*inputs)


@dataclass(frozen=True)
class AssistedCodec(AimCodec):
    """`rl`: the fit tracker runs alongside; the action corrects its prediction and picks the radius."""

    mode: ClassVar[str] = "assisted"
    initial_radius_factor: ClassVar[float] = 0.5
    residual_deg: positive() = 0.05
    radius_range_deg: tuple[positive(), positive()] = (0.3, 1.5)
    # The prediction and its velocity enter the observation in degrees, whatever the residual (in
    # units of this, which only a beam scale changes: `scaled`).
    observation_step_deg: positive() = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.radius_range_deg[0] >= self.radius_range_deg[1]:
            raise ValueError(f"radius_range_deg needs lo < hi, got {self.radius_range_deg!r}")

    @cached_property
    def builder(self) -> AssistedObservationBuilder:
        return AssistedObservationBuilder(max_radius_deg=self.radius_range_deg[1],
                                          max_step_deg=self.observation_step_deg)

    @property
    def largest_radius_deg(self) -> float:
        return self.radius_range_deg[1]

    def radius_deg(self, factor):
        lo, hi = self.radius_range_deg
        return lo + factor * (hi - lo)

    def scaled(self, k: float) -> "AssistedCodec":
        k = _beam_scale(k)
        lo, hi = self.radius_range_deg
        return dataclasses.replace(self, residual_deg=self.residual_deg * k, radius_range_deg=(lo * k, hi * k),
                                   observation_step_deg=self.observation_step_deg * k)

    def _base(self, prev_aim, pred):
        if pred is None:
            raise ValueError("the assisted codec corrects the fit tracker's prediction: pass pred")
        return np.asarray(pred, dtype=float), self.residual_deg

    def _build(self, inputs, centre, pred, velocity):
        if pred is None or velocity is None:
            raise ValueError("the assisted observation needs the fit tracker's prediction and velocity")
        p = np.asarray(pred, dtype=float)
        pu, pv = coords.local_offsets(centre[:, 0], centre[:, 1], p[:, 0], p[:, 1])
        # A rate in Y is worth cos(X) of it on the sky.
        vel_uv = np.asarray(velocity, dtype=float) * np.stack([np.ones(len(centre)), np.cos(np.radians(centre[:, 0]))],
                                                              axis=-1)
        return self.builder.build_assisted(*inputs, np.stack([pu, pv], axis=-1), vel_uv)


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


@dataclass(frozen=True)
class ScheduleCodec(Codec):
    """`rl` on top of the conscan tracker (agent_svc/policies/conscan.py), which estimates; the
    network schedules its measurements.  Each step, before the scan, it sees the tracker's state
    and the comparison conscan is about to make (the best scan radius against not scanning at all,
    with their costs): FEATURE_NAMES.  Its action scales the two sides of it:

        a[0] in [-1, 1]: the scan radius is conscan's times radius_scale_max ** a[0] (within its grid);
        a[1] in [-1, 1]: the no-scan option's cost is conscan's divided by skip_scale_max ** a[1], so a
                         positive a[1] skips more readily (never more than conscan's max_skips in a
                         row, and only where there is an ephemeris to skip on).

    An action of zero is conscan itself, so training starts from the classical tracker and can only
    learn where the signal says its fixed exchange rate (aim_weight, skip_factor) is wrong: at another
    SNR, while acquiring, after an alarm, on a walk.  The training environment
    (trainer_svc/schedule_env.py) and the live policy (agent_svc/policies/rl.py, ScheduledRLPolicy) run
    the same ConscanBatch and call the same `features` and `decode`.  Every feature is in units of the
    beam or of the tracker's own settings, so a model trained on a 2 deg beam reads a narrow beam's
    state the same way (`scaled` is the codec itself)."""

    mode: ClassVar[str] = "scheduled"
    action_size: ClassVar[int] = 2
    rewards: ClassVar[tuple[str, ...]] = ("signal",)
    # Every scheduled card without receiver_noise was trained with a tracker that did not count it.
    LEGACY: ClassVar[dict[str, Any]] = {"receiver_noise": False}
    radius_scale_max: Above1 = 2.0
    skip_scale_max: Above1 = 10.0
    # The tracker counts the receiver estimator's noise (ConscanSettings.samples_per_dwell): a card
    # written before it did has not (LEGACY), and its tracker runs as it learned.
    receiver_noise: bool = True

    @property
    def builder(self) -> FeatureSpace:
        return FeatureSpace(len(FEATURE_NAMES))

    def scaled(self, k: float) -> "ScheduleCodec":
        """The same codec for a beam k times as wide: every feature is in the beam's units already."""
        _beam_scale(k)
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


CODECS: dict[str, type[Codec]] = {c.mode: c for c in (PaperCodec, AssistedCodec, ScheduleCodec)}
PAPER, ASSISTED, SCHEDULED = PaperCodec(), AssistedCodec(), ScheduleCodec()  # the defaults


def codec_from_env(env: Mapping[str, Any], mode: str | None = None) -> Codec:
    """The codec of an env config given as a mapping (EnvConfig's fields, a card's "env"): its "mode"
    picks the codec, whose own fields are read (a field it lacks is what cards before the field had:
    the codec's LEGACY); other keys are ignored.  mode, where given, is the one the caller needs: the
    default for an env that names none, an error for one that names another."""
    if not isinstance(env, Mapping):
        raise ValueError(f"an env config is a mapping of its fields, got {type(env).__name__}")
    got = env.get("mode", mode or PaperCodec.mode)
    if not isinstance(got, str) or got not in CODECS:
        raise ValueError(f"unknown env mode {got!r}; known: {', '.join(CODECS)}")
    if mode is not None and got != mode:
        raise ValueError(f"env mode {got!r} where {mode!r} is needed")
    cls = CODECS[got]
    fields = {f.name: env[f.name] for f in dataclasses.fields(cls) if f.name in env}
    return cls(**{**cls.LEGACY, **fields})


def from_card(card: Mapping[str, Any], mode: str | None = None) -> Codec:
    """The codec of a model card (card.json): its "env" section, the defaults where it has none."""
    if not isinstance(card, Mapping):
        raise ValueError(f"a model card is a JSON object, got {type(card).__name__}")
    return codec_from_env(card.get("env", {}), mode)

