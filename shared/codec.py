"""What a learned policy's action and observation mean: one codec per protocol, for training and the dish.

A codec decodes the network's action (n, 3) in [-1, 1] into the next aim and scan radius, and
encodes a step's measurements into the observation the network sees (shared/observation.py's
builders, at the codec's own scale).  Arrays carry a leading environment axis: the training
environment (trainer_svc/env.py) steps n dishes, the live agent (agent_svc/policies/rl.py) one.
Both go through the codec, so a model acts on the dish as it learned to.  A model's card keeps
the env config it was trained with; its codec fields rebuild the codec (from_card).

    paper (`rl-paper`, the paper's section 2.3): the action's (u, v) moves the aim from the
        previous aim, in sky offsets, by up to max_step_deg per axis; (a + 1) / 2 of its third
        value is the next radius factor, in [min_radius_factor, 1], of max_radius_deg.
    assisted (`rl`): the fit tracker's prediction for the coming aim is the base and (u, v)
        corrects it by up to residual_deg; the radius factor places the radius in radius_range_deg.

The action scale's defaults are declared here, once (EnvConfig's fields take theirs from here).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar, NamedTuple

import numpy as np

from shared import coords
from shared.observation import SIGNAL_FLOORS, AssistedObservationBuilder, ObservationBuilder, SignalNormaliser


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: Any) -> float:
    if _number(name, value) <= 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return float(value)


class Decoded(NamedTuple):
    """Actions decoded, per environment."""

    aim: np.ndarray            # (n, 2) the new aim X/Y
    prev_step_uv: np.ndarray   # (n, 2) sky offsets from the previous aim to the new one
    radius_factor: np.ndarray  # (n,) of the next scan
    radius_deg: np.ndarray     # (n,) of the next scan


@dataclass(frozen=True)
class Codec(ABC):
    """What both protocols share: the radius factor's floor, decoding, and the scan's part of the observation."""

    mode: ClassVar[str]
    initial_radius_factor: ClassVar[float]  # the first scan's, before any action
    min_radius_factor: float = 0.05
    # What a normalised level of 0 is (shared/observation.py SignalNormaliser): the noise level, or,
    # for a card written before this was a setting, the weakest level seen (LEGACY_SIGNAL_FLOOR).
    signal_floor: str = "noise"

    def __post_init__(self) -> None:
        factor = _number("min_radius_factor", self.min_radius_factor)
        if not 0.0 <= factor <= 1.0:
            raise ValueError(f"min_radius_factor must be in [0, 1], got {factor!r}")
        object.__setattr__(self, "min_radius_factor", factor)
        if self.signal_floor not in SIGNAL_FLOORS:
            raise ValueError(f"signal_floor must be one of {', '.join(SIGNAL_FLOORS)}, got {self.signal_floor!r}")

    def normaliser(self, n: int = 1) -> SignalNormaliser:
        """A session's signal normaliser for n dishes, at this codec's floor."""
        return SignalNormaliser(n, self.signal_floor)

    @property
    @abstractmethod
    def builder(self) -> ObservationBuilder:
        """The observation builder at this codec's scale."""

    @property
    @abstractmethod
    def largest_radius_deg(self) -> float:
        """The widest scan it may ask for (radius factor 1)."""

    @abstractmethod
    def radius_deg(self, factor):
        """The scan radius (deg) of radius factors (a float or an array)."""

    @abstractmethod
    def scaled(self, k: float) -> "Codec":
        """The same codec for a beam k times as wide as the one the model was trained on: every angle
        of the action and of the observation in units k times as large, so the network sees the
        dimensionless scan it learned (a Gaussian beam looks the same in units of its width)."""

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
class PaperCodec(Codec):
    """`rl-paper`: the paper's protocol; its observation is in units of the largest radius and step."""

    mode: ClassVar[str] = "paper"
    initial_radius_factor: ClassVar[float] = 1.0
    max_radius_deg: float = 1.0
    max_step_deg: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("max_radius_deg", "max_step_deg"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))

    @cached_property
    def builder(self) -> ObservationBuilder:
        return ObservationBuilder(max_radius_deg=self.max_radius_deg, max_step_deg=self.max_step_deg)

    @property
    def largest_radius_deg(self) -> float:
        return self.max_radius_deg

    def radius_deg(self, factor):
        return self.max_radius_deg * factor

    def scaled(self, k: float) -> "PaperCodec":
        k = _positive("beam scale", k)
        return dataclasses.replace(self, max_radius_deg=self.max_radius_deg * k, max_step_deg=self.max_step_deg * k)

    def _base(self, prev_aim, pred):
        return prev_aim, self.max_step_deg

    def _build(self, inputs, centre, pred, velocity):
        return self.builder.build(*inputs)


@dataclass(frozen=True)
class AssistedCodec(Codec):
    """`rl`: the fit tracker runs alongside; the action corrects its prediction and picks the radius."""

    mode: ClassVar[str] = "assisted"
    initial_radius_factor: ClassVar[float] = 0.5
    residual_deg: float = 0.05
    radius_range_deg: tuple[float, float] = (0.3, 1.5)
    # The prediction and its velocity enter the observation in degrees, whatever the residual (in
    # units of this, which only a beam scale changes: `scaled`).
    observation_step_deg: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "residual_deg", _positive("residual_deg", self.residual_deg))
        object.__setattr__(self, "observation_step_deg", _positive("observation_step_deg", self.observation_step_deg))
        r = self.radius_range_deg
        if isinstance(r, str) or not isinstance(r, Sequence) or len(r) != 2:
            raise ValueError(f"radius_range_deg must be a pair (lo, hi) of degrees, got {r!r}")
        lo, hi = (_positive("radius_range_deg", v) for v in r)
        if lo >= hi:
            raise ValueError(f"radius_range_deg needs lo < hi, got {r!r}")
        object.__setattr__(self, "radius_range_deg", (lo, hi))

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
        k = _positive("beam scale", k)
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


LEGACY_SIGNAL_FLOOR = "seen"  # what every model card without a signal_floor was trained with
CODECS: dict[str, type[Codec]] = {PaperCodec.mode: PaperCodec, AssistedCodec.mode: AssistedCodec}
PAPER, ASSISTED = PaperCodec(), AssistedCodec()  # the defaults


def codec_from_env(env: Mapping[str, Any], mode: str | None = None) -> Codec:
    """The codec of an env config given as a mapping (EnvConfig's fields, a card's "env"): its "mode"
    picks the codec, whose own fields are read; other keys are ignored.  mode, where given, is the one
    the caller needs: the default for an env that names none, an error for one that names another."""
    if not isinstance(env, Mapping):
        raise ValueError(f"an env config is a mapping of its fields, got {type(env).__name__}")
    got = env.get("mode", mode or PaperCodec.mode)
    if not isinstance(got, str) or got not in CODECS:
        raise ValueError(f"unknown env mode {got!r}; known: {', '.join(CODECS)}")
    if mode is not None and got != mode:
        raise ValueError(f"env mode {got!r} where {mode!r} is needed")
    cls = CODECS[got]
    fields = {f.name: env[f.name] for f in dataclasses.fields(cls) if f.name in env}
    fields.setdefault("signal_floor", LEGACY_SIGNAL_FLOOR)  # an env config has it; an older card does not
    return cls(**fields)


def from_card(card: Mapping[str, Any], mode: str | None = None) -> Codec:
    """The codec of a model card (card.json): its "env" section, the defaults where it has none."""
    if not isinstance(card, Mapping):
        raise ValueError(f"a model card is a JSON object, got {type(card).__name__}")
    return codec_from_env(card.get("env", {}), mode)

