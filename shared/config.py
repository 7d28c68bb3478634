"""Configuration, declared once with its defaults (the paper's values) and checked.

A TOML file may carry any of the sections below; what it leaves out keeps its
default.  Unknown sections or keys, wrong types and out-of-range values are
errors that name the section and key.  The same loader reads scenario files
(see shared/scenario.py), which add [scenario], [target] and [agent].
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from shared.schema import SchemaError, _check_value, spec

T = TypeVar("T")

NOISE_PROFILES = ("paper-additive", "paper-multiplicative")
TIMING_MODELS = ("paper", "servo")
DEFAULT_SITE = "kmitl"  # the paper's dish at KMITL, Bangkok: the site every key is scoped by unless told

# Table 2 of the paper (the KMITL dish) and Table 4 (its simulation).
SERVO_PRESETS = {
    "table4": {"rate_x_deg_s": 0.1, "rate_y_deg_s": 0.1},
    "table2": {"rate_x_deg_s": 0.15, "rate_y_deg_s": 0.30},  # X secondary 0.15, Y primary 0.30
}


class ConfigError(ValueError):
    """A configuration or scenario file that cannot be used; says where and why."""


@dataclass(frozen=True)
class SiteConfig:
    name: str = DEFAULT_SITE
    lat_deg: float = spec(-90.0, 90.0, default=13.730872)
    lon_deg: float = spec(-180.0, 360.0, default=100.787426)
    height_m: float = spec(-500.0, 9000.0, default=5.0)
    elevation_limit_deg: float = spec(0.0, 89.0, default=10.0)
    utc_offset_hours: float = spec(-14.0, 14.0, default=7.0)


@dataclass(frozen=True)
class MountConfig:
    driver: str = spec(choices=("sim",), default="sim")
    x_min_deg: float = spec(-90.0, 90.0, default=-85.0)
    x_max_deg: float = spec(-90.0, 90.0, default=85.0)
    y_min_deg: float = spec(-90.0, 90.0, default=-85.0)
    y_max_deg: float = spec(-90.0, 90.0, default=85.0)
    rate_x_deg_s: float = spec(1e-4, 10.0, default=0.1)
    rate_y_deg_s: float = spec(1e-4, 10.0, default=0.1)
    deadband_deg: float = spec(0.0, 1.0, default=0.0005, doc="no drive below this (encoder resolution)")
    watchdog_s: float = spec(0.1, 600.0, default=3.0, doc="wall seconds of commander silence before a stop")
    stow_x_deg: float = spec(-90.0, 90.0, default=0.0)
    stow_y_deg: float = spec(-90.0, 90.0, default=0.0)

    def check(self) -> None:
        if self.x_min_deg >= self.x_max_deg or self.y_min_deg >= self.y_max_deg:
            raise ConfigError("[mount]: each axis needs min < max")


@dataclass(frozen=True)
class ReceiverConfig:
    source: str = spec(choices=("sim",), default="sim")
    sample_rate_hz: float = spec(1e3, 1e8, default=1.0e6, doc="complex rate of the channel the estimator sees")
    samples_per_dwell: int = spec(64, 1 << 20, default=2048)
    carrier_bin: int = spec(1, 1 << 19, default=256)
    search_bins: int = spec(0, 64, default=2)
    floor_dwells: int = spec(1, 1 << 20, default=256, doc="dwells the noise floor is averaged over")
    peak_snr_db: float = spec(-30.0, 80.0, default=30.0, doc="carrier-to-noise on source, on axis")


@dataclass(frozen=True)
class SimConfig:
    noise_profile: str = spec(choices=NOISE_PROFILES, default="paper-additive")
    timing: str = spec(choices=TIMING_MODELS, default="paper")
    moving_period_s: float = spec(0.0, 3600.0, default=10.0)
    measuring_period_s: float = spec(0.0, 3600.0, default=4.0)
    moves_per_step: int = spec(1, 100, default=4)
    dwells_per_step: int = spec(1, 100, default=4)
    servo: str = spec(choices=tuple(SERVO_PRESETS), default="table4")
    settle_s: float = spec(0.0, 60.0, default=0.0, doc="servo timing: settling after each move")
    paper_slew_deg: float = spec(0.0, 180.0, default=5.0,
                                 doc="paper timing: a move longer than this on an axis is a slew at the axis rates")
    beamwidth_deg: float = spec(1e-3, 90.0, default=2.0)
    snr_acc: float = spec(0.0, 1.0, default=0.95)
    pointing_error: float = spec(0.0, 10.0, default=0.01, doc="Acc_ctr: deg (additive) or fraction (multiplicative)")
    encoder_error: float = spec(0.0, 10.0, default=0.001, doc="Acc_encoder: deg (additive) or fraction")
    pointing_model_x_deg: float = spec(-10.0, 10.0, default=0.0, doc="beam offset from the encoder frame")
    pointing_model_y_deg: float = spec(-10.0, 10.0, default=0.0)
    speed: float = spec(0.0, 1e6, default=0.0, doc="pace the sim clock at N x real time; 0 = as fast as possible")

    @property
    def servo_rates(self) -> tuple[float, float]:
        p = SERVO_PRESETS[self.servo]
        return p["rate_x_deg_s"], p["rate_y_deg_s"]

    @property
    def dwell_s(self) -> float:
        """Dwell of one measurement in paper timing (the measuring period shared by the dwells)."""
        return self.measuring_period_s / self.dwells_per_step


@dataclass(frozen=True)
class Config:
    site: SiteConfig = field(default_factory=SiteConfig)
    mount: MountConfig = field(default_factory=MountConfig)
    receiver: ReceiverConfig = field(default_factory=ReceiverConfig)
    sim: SimConfig = field(default_factory=SimConfig)


def build(cls: type[T], data: Any, where: str) -> T:
    """Build a config dataclass from a map, checking keys, types and ranges."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"[{where}] must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(k for k in data if k not in fields)
    if unknown:
        raise ConfigError(f"[{where}]: unknown key(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    values = {}
    for name, f in fields.items():
        if name not in data:
            continue
        if dataclasses.is_dataclass(hints[name]):
            values[name] = build(hints[name], data[name], f"{where}.{name}" if where else name)
            continue
        try:
            values[name] = _check_value(where or "config", name, data[name], hints[name], f.metadata)
        except SchemaError as exc:
            raise ConfigError(f"[{where}] {exc}".replace(f"{where or 'config'}: ", "")) from None
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check:
        check()
    return obj


def to_dict(obj: Any) -> dict:
    return dataclasses.asdict(obj)


def read_toml(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"no such file: {p}")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None


def load_config(path: str | Path | None = None, data: dict | None = None) -> Config:
    """The deployment config: defaults, overridden by a TOML file (scenario sections ignored)."""
    raw = dict(data or {})
    if path is not None:
        raw = read_toml(path)
    own = {k: v for k, v in raw.items() if k in {f.name for f in dataclasses.fields(Config)}}
    foreign = set(raw) - set(own) - {"scenario", "target", "agent"}
    if foreign:
        raise ConfigError(f"unknown section(s) {', '.join(sorted(foreign))}; known: site, mount, receiver, sim"
                          " (and scenario, target, agent in scenario files)")
    return build(Config, own, "")
