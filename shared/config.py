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

from shared.fields import SchemaError, _check_value, spec

T = TypeVar("T")

NOISE_PROFILES = ("paper-additive", "paper-multiplicative")
TIMING_MODELS = ("paper", "servo")
# The hardware behind each service, by the name a configuration gives: each has its factory in its
# service (mount_svc/drivers, sdr_svc/sources), which checks at import that it has one for every name.
MOUNT_DRIVERS = ("sim", "rotctld")
RECEIVER_SOURCES = ("sim", "iio", "rtlsdr", "sigmf")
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
class RotctldConfig:
    """Where Hamlib's rotctld listens, and how the driver follows a move (mount_svc/drivers/rotctld.py)."""

    host: str = "127.0.0.1"
    port: int = spec(1, 65535, default=4533)
    poll_s: float = spec(0.01, 10.0, default=0.2, doc="position polls while a move runs")
    tolerance_deg: float = spec(0.001, 5.0, default=0.1, doc="a move has arrived within this, per axis")
    stall_s: float = spec(0.5, 600.0, default=10.0, doc="a move that makes no progress this long is a fault")
    timeout_s: float = spec(0.1, 60.0, default=3.0, doc="connect and reply timeout")


@dataclass(frozen=True)
class MountConfig:
    driver: str = spec(choices=MOUNT_DRIVERS, default="sim")
    geometry: str = spec(choices=("xy", "azel"), default="xy",
                         doc="xy: the paper's X-over-Y mount; azel: an Az/El mount (every Hamlib rotator)")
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
    # An Az/El mount (geometry = "azel"): the cable wrap, the elevation range, the zenith keyhole.
    az_min_deg: float = spec(-540.0, 540.0, default=0.0)
    az_max_deg: float = spec(-540.0, 540.0, default=450.0)
    el_min_deg: float = spec(-10.0, 90.0, default=0.0)
    el_max_deg: float = spec(0.0, 180.0, default=90.0)
    keyhole_deg: float = spec(0.0, 30.0, default=1.0, doc="cone around the zenith an Az/El mount will not enter")
    rate_az_deg_s: float = spec(1e-4, 30.0, default=6.0)
    rate_el_deg_s: float = spec(1e-4, 30.0, default=6.0)
    stow_az_deg: float = spec(-540.0, 540.0, default=0.0)
    stow_el_deg: float = spec(-10.0, 180.0, default=90.0)
    rotctld: RotctldConfig = field(default_factory=RotctldConfig)

    def check(self) -> None:
        if self.x_min_deg >= self.x_max_deg or self.y_min_deg >= self.y_max_deg:
            raise ConfigError("[mount]: each axis needs min < max")
        if self.az_min_deg >= self.az_max_deg or self.el_min_deg >= self.el_max_deg:
            raise ConfigError("[mount]: az_min_deg < az_max_deg and el_min_deg < el_max_deg are needed")
        if self.az_max_deg - self.az_min_deg < 360.0 and self.geometry == "azel":
            raise ConfigError("[mount]: an Az/El mount needs at least a full turn of azimuth (az_max_deg - az_min_deg >= 360)")
        if self.driver == "rotctld" and self.geometry != "azel":
            raise ConfigError('[mount]: driver = "rotctld" drives Hamlib rotators, which are Az/El: set geometry = "azel"')

    @property
    def axis_rates(self) -> tuple[float, float]:
        """The driver's rate limit of each axis, in the geometry's axes."""
        if self.geometry == "azel":
            return self.rate_az_deg_s, self.rate_el_deg_s
        return self.rate_x_deg_s, self.rate_y_deg_s

    @property
    def stow_axes(self) -> tuple[float, float]:
        if self.geometry == "azel":
            return self.stow_az_deg, self.stow_el_deg
        return self.stow_x_deg, self.stow_y_deg


@dataclass(frozen=True)
class ReceiverConfig:
    source: str = spec(choices=RECEIVER_SOURCES, default="sim",
                       doc="sim: the simulator; iio: an AD9361 (Pluto, FMCOMMS); rtlsdr; sigmf: play a recording")
    sample_rate_hz: float = spec(1e3, 1e8, default=1.0e6, doc="complex rate of the channel the estimator sees")
    samples_per_dwell: int = spec(64, 1 << 20, default=2048)
    carrier_bin: int = spec(1, 1 << 19, default=256)
    search_bins: int = spec(0, 64, default=2)
    floor_dwells: int = spec(1, 1 << 20, default=256, doc="dwells the noise floor is averaged over")
    peak_snr_db: float = spec(-30.0, 80.0, default=30.0, doc="carrier-to-noise on source, on axis")
    # The hydrogen line (mode = "hi"; docs/ARCHITECTURE.md "Hydrogen line"): lo_hz tunes the band; the
    # dwell's spectrum has `channels` channels, its baseline fitted outside the line's window (LSRK).
    mode: str = spec(choices=("carrier", "hi"), default="carrier",
                     doc="carrier: a beacon's SNR; hi: the SNR of the 21 cm line in the dwell's spectrum")
    rest_frequency_hz: float = spec(1e6, 1e11, default=1420.405751768e6, doc="hi: the line's rest frequency (HI)")
    channels: int = spec(16, 1 << 16, default=256, doc="hi: FFT length; a dwell's segments of it are averaged")
    line_center_kms: float = spec(-3e4, 3e4, default=-180.0, doc="hi: centre of the line window, LSRK radio (M33's)")
    line_window_kms: float = spec(1.0, 3e4, default=280.0, doc="hi: width of the window the line is summed over")
    baseline_order: int = spec(0, 5, default=1, doc="hi: polynomial fitted to the channels outside the window")
    spectra_dir: str = spec(default="", max_len=4096, doc="hi: write each dwell's spectrum as FITS here; empty: off")
    # A real receiver (source iio or rtlsdr; docs/OPERATIONS.md "Receivers") and SigMF playback.  The
    # device's limits are checked when the service maps these to the driver (sdr_svc/sources).
    uri: str = spec(default="ip:192.168.2.1", doc="iio: the IIO context (ip:HOST, usb:BUS.DEV.N, local:)")
    device_index: int = spec(0, 255, default=0, doc="rtlsdr: which dongle, when serial is empty")
    serial: str = spec(default="", doc="rtlsdr: the dongle's serial number (rtl_eeprom) instead of device_index")
    lo_hz: float = spec(1e6, 7e9, default=851.0e6,
                        doc="tuned centre frequency: the paper's 11.451 GHz beacon leaves its LNB at 851 MHz")
    rf_bandwidth_hz: float = spec(0.0, 6e7, default=0.0, doc="iio: analog filter bandwidth; 0 = the hardware sample rate")
    decimation: int = spec(1, 64, default=1,
                           doc="the device samples at sample_rate_hz x decimation; the service low-passes and decimates")
    gain_mode: str = spec(choices=("manual", "slow_attack", "fast_attack", "hybrid", "auto"), default="manual",
                          doc="manual keeps the noise floor still (an AGC moves it between dwells); "
                              "iio: manual/slow_attack/fast_attack/hybrid; rtlsdr: manual/auto")
    gain_db: float = spec(-10.0, 80.0, default=40.0, doc="manual gain (iio: -3..71 dB; rtlsdr: 0..50 dB)")
    ppm: int = spec(-1000, 1000, default=0, doc="rtlsdr: frequency correction of the dongle's crystal, ppm")
    sigmf_path: str = spec(default="", max_len=4096, doc="sigmf: the recording to play (.sigmf-meta or .sigmf-data)")


@dataclass(frozen=True)
class SimPointingConfig:
    """[sim.pointing]: the simulated mount's pointing model beyond its index offsets ([sim]
    pointing_model_x_deg / _y_deg): one coefficient per term of shared/physics/pointing_model.py, in
    degrees, for either geometry (xy: C, NP, TN, TU, TF; azel: CA, NPAE, AN, AE, TF)."""

    collimation_deg: float = spec(-5.0, 5.0, default=0.0,
                                  doc="the beam leans by this off perpendicular to the second axis (X, or El)")
    nonperpendicularity_deg: float = spec(-5.0, 5.0, default=0.0, doc="the axes' angle is 90 deg plus this")
    tilt_north_deg: float = spec(-5.0, 5.0, default=0.0,
                                 doc="the first axis tilted north: xy, the Y axis' east end turned north; "
                                     "azel, the azimuth axis' top leaning north")
    tilt_cross_deg: float = spec(-5.0, 5.0, default=0.0,
                                 doc="the first axis tilted across: xy, the Y axis' east end raised; "
                                     "azel, the azimuth axis' top leaning east")
    droop_deg: float = spec(-5.0, 5.0, default=0.0, doc="gravity droop: the beam sags by this x cos(El)")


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
    # The hydrogen line ([receiver] mode = "hi"): the target's profile (shared/physics/hi_line.py) and its strength.
    hi_profile: str = spec(choices=("M33",), default="M33", doc="the HI profile the target is given (hi_line.PROFILES)")
    hi_line_to_noise: float = spec(0.0, 1e4, default=10.0,
                                   doc="the profile's peak over the receiver noise (T_peak / T_sys), on axis")
    pointing_error: float = spec(0.0, 10.0, default=0.01, doc="Acc_ctr: deg (additive) or fraction (multiplicative)")
    encoder_error: float = spec(0.0, 10.0, default=0.001, doc="Acc_encoder: deg (additive) or fraction")
    pointing_model_x_deg: float = spec(-10.0, 10.0, default=0.0,
                                       doc="index offset of axis 1 (X, or Az): the beam is off the encoder frame by it")
    pointing_model_y_deg: float = spec(-10.0, 10.0, default=0.0, doc="index offset of axis 2 (Y, or El)")
    pointing: SimPointingConfig = field(default_factory=SimPointingConfig)  # [sim.pointing]: the other terms
    speed: float = spec(0.0, 1e6, default=0.0, doc="pace the sim clock at N x real time; 0 = as fast as possible")
    dish: str = spec(choices=("model", "telemetry"), default="model",
                     doc="model: the sim moves the dish; telemetry: a real mount does, and the sim reads where "
                         "from the mount's telemetry (sky and receiver only, on the wall clock)")
    power_up_offset_deg: float = spec(-10.0, 10.0, default=0.0,
                                      doc="the incremental encoders' error at power-up, until the mount homes")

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

    @property
    def needs_simulator(self) -> bool:
        """Whether a simulator must run: it is the mount's hardware or the receiver's (with a real
        mount, `[sim] dish = "telemetry"`).  A real mount and a real receiver need none, and a
        simulator beside them would answer truth queries about a sky it does not see."""
        return self.mount.driver == "sim" or self.receiver.source == "sim"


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
