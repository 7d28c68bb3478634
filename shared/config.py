"""Configuration, declared once with its defaults (the paper's values) and checked.

A TOML file may carry any of the sections below; what it leaves out keeps its
default.  Unknown sections or keys, wrong types and out-of-range values are
errors that name the section and key.  The same loader reads scenario files
(see shared/scenario.py), which add [scenario], [target] and [agent].
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import msgspec

from shared.fields import SchemaError, Str, _clip, check_maps, explain, integer, real, text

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
    # An X-over-Y pedestal for low Earth orbit passes (5 deg/s an axis).
    "xy-leo": {"rate_x_deg_s": 5.0, "rate_y_deg_s": 5.0},
    # A Yaesu G-5500 Az/El rotator (axis 1 azimuth, 360 deg in 58 s; axis 2 elevation, 180 deg in 67 s).
    "g5500": {"rate_x_deg_s": 6.2, "rate_y_deg_s": 2.7},
}


class ConfigError(ValueError):
    """A configuration or scenario file that cannot be used; says where and why."""


@dataclass(frozen=True)
class SiteConfig:
    name: Str = DEFAULT_SITE
    lat_deg: real(-90.0, 90.0) = 13.730872
    lon_deg: real(-180.0, 360.0) = 100.787426
    height_m: real(-500.0, 9000.0) = 5.0
    elevation_limit_deg: real(0.0, 89.0) = 10.0
    utc_offset_hours: real(-14.0, 14.0) = 7.0


@dataclass(frozen=True)
class RotctldConfig:
    """Where Hamlib's rotctld listens, and how the driver follows a move (mount_svc/drivers/rotctld.py)."""

    host: Str = "127.0.0.1"
    port: integer(1, 65535) = 4533
    poll_s: real(0.01, 10.0) = 0.2  # position polls while a move runs
    tolerance_deg: real(0.001, 5.0) = 0.1  # a move has arrived within this, per axis
    stall_s: real(0.5, 600.0) = 10.0  # a move that makes no progress this long is a fault
    timeout_s: real(0.1, 60.0) = 3.0  # connect and reply timeout
    follow_s: real(0.1, 10.0) = 0.5  # a goto's drift is followed by a P command this often (Gpredict: about 1 s)


@dataclass(frozen=True)
class MountConfig:
    driver: Literal[MOUNT_DRIVERS] = "sim"
    geometry: Literal["xy", "azel"] = "xy"  # xy: the paper's X-over-Y mount; azel: an Az/El mount (every Hamlib rotator)
    x_min_deg: real(-90.0, 90.0) = -85.0
    x_max_deg: real(-90.0, 90.0) = 85.0
    y_min_deg: real(-90.0, 90.0) = -85.0
    y_max_deg: real(-90.0, 90.0) = 85.0
    rate_x_deg_s: real(1e-4, 10.0) = 0.1
    rate_y_deg_s: real(1e-4, 10.0) = 0.1
    deadband_deg: real(0.0, 1.0) = 0.0005  # no drive below this (encoder resolution)
    watchdog_s: real(0.1, 600.0) = 3.0  # wall seconds of commander silence before a stop
    drift_report_s: real(0.1, 60.0) = 0.5  # a dwell on the move: the encoders are read and published this often
    stow_x_deg: real(-90.0, 90.0) = 0.0
    stow_y_deg: real(-90.0, 90.0) = 0.0
    # An Az/El mount (geometry = "azel"): the cable wrap, the elevation range, the zenith keyhole.
    az_min_deg: real(-540.0, 540.0) = 0.0
    az_max_deg: real(-540.0, 540.0) = 450.0
    el_min_deg: real(-10.0, 90.0) = 0.0
    el_max_deg: real(0.0, 180.0) = 90.0
    keyhole_deg: real(0.0, 30.0) = 1.0  # cone around the zenith an Az/El mount will not enter
    rate_az_deg_s: real(1e-4, 30.0) = 6.0
    rate_el_deg_s: real(1e-4, 30.0) = 6.0
    stow_az_deg: real(-540.0, 540.0) = 0.0
    stow_el_deg: real(-10.0, 180.0) = 90.0
    rotctld: RotctldConfig = field(default_factory=RotctldConfig)

    def __post_init__(self) -> None:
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
    # sim: the simulator; iio: an AD9361 (Pluto, FMCOMMS); rtlsdr; sigmf: play a recording
    source: Literal[RECEIVER_SOURCES] = "sim"
    sample_rate_hz: real(1e3, 1e8) = 1.0e6  # complex rate of the channel the estimator sees
    samples_per_dwell: integer(64, 1 << 20) = 2048
    carrier_bin: integer(1, 1 << 19) = 256
    search_bins: integer(0, 64) = 2
    floor_dwells: integer(1, 1 << 20) = 256  # dwells the noise floor is averaged over
    # carrier mode: search each dwell for interference and estimate without it (sdr_svc/flagging.py)
    flagging: bool = True
    peak_snr_db: real(-30.0, 80.0) = 30.0  # carrier-to-noise on source, on axis
    # The hydrogen line (mode = "hi"; docs/ARCHITECTURE.md "Hydrogen line"): lo_hz tunes the band; the
    # dwell's spectrum has `channels` channels, its baseline fitted outside the line's window (LSRK).
    # carrier: a beacon's SNR; hi: the SNR of the 21 cm line in the dwell's spectrum
    mode: Literal["carrier", "hi"] = "carrier"
    rest_frequency_hz: real(1e6, 1e11) = 1420.405751768e6  # hi: the line's rest frequency (HI)
    channels: integer(16, 1 << 16) = 256  # hi: FFT length; a dwell's segments of it are averaged
    line_center_kms: real(-3e4, 3e4) = -180.0  # hi: centre of the line window, LSRK radio (M33's)
    line_window_kms: real(1.0, 3e4) = 280.0  # hi: width of the window the line is summed over
    baseline_order: integer(0, 5) = 1  # hi: polynomial fitted to the channels outside the window
    spectra_dir: text(4096) = ""  # hi: write each dwell's spectrum as FITS here; empty: off
    # A real receiver (source iio or rtlsdr; docs/OPERATIONS.md "Receivers") and SigMF playback.  The
    # device's limits are checked when the service maps these to the driver (sdr_svc/sources).
    uri: text() = "ip:192.168.2.1"  # iio: the IIO context (ip:HOST, usb:BUS.DEV.N, local:)
    device_index: integer(0, 255) = 0  # rtlsdr: which dongle, when serial is empty
    serial: text() = ""  # rtlsdr: the dongle's serial number (rtl_eeprom) instead of device_index
    lo_hz: real(1e6, 7e9) = 851.0e6  # tuned centre frequency: the paper's 11.451 GHz beacon leaves its LNB at 851 MHz
    rf_bandwidth_hz: real(0.0, 6e7) = 0.0  # iio: analog filter bandwidth; 0 = the hardware sample rate
    # the device samples at sample_rate_hz x decimation; the service low-passes and decimates
    decimation: integer(1, 64) = 1
    # manual keeps the noise floor still (an AGC moves it between dwells); iio: manual/slow_attack/fast_attack/hybrid;
    # rtlsdr: manual/auto
    gain_mode: Literal["manual", "slow_attack", "fast_attack", "hybrid", "auto"] = "manual"
    gain_db: real(-10.0, 80.0) = 40.0  # manual gain (iio: -3..71 dB; rtlsdr: 0..50 dB)
    ppm: integer(-1000, 1000) = 0  # rtlsdr: frequency correction of the dongle's crystal, ppm
    sigmf_path: text(4096) = ""  # sigmf: the recording to play (.sigmf-meta or .sigmf-data)


@dataclass(frozen=True)
class SimPointingConfig:
    """[sim.pointing]: the simulated mount's pointing model beyond its index offsets ([sim]
    pointing_model_x_deg / _y_deg): one coefficient per term of shared/physics/pointing_model.py, in
    degrees, for either geometry (xy: C, NP, TN, TU, TF; azel: CA, NPAE, AN, AE, TF)."""

    collimation_deg: real(-5.0, 5.0) = 0.0  # the beam leans by this off perpendicular to the second axis (X, or El)
    nonperpendicularity_deg: real(-5.0, 5.0) = 0.0  # the axes' angle is 90 deg plus this
    # the first axis tilted north: xy, the Y axis' east end turned north; azel, the azimuth axis' top leaning north
    tilt_north_deg: real(-5.0, 5.0) = 0.0
    # the first axis tilted across: xy, the Y axis' east end raised; azel, the azimuth axis' top leaning east
    tilt_cross_deg: real(-5.0, 5.0) = 0.0
    droop_deg: real(-5.0, 5.0) = 0.0  # gravity droop: the beam sags by this x cos(El)


@dataclass(frozen=True)
class SimRfiConfig:
    """[sim.rfi]: interference and receiver drift in the simulated IQ (shared/physics/interference.py),
    each off by default.  Each draws from its own generator, seeded by `seed` and its name, so turning
    one on changes no other draw (and a scenario without them keeps its figures to the bit).  INRs
    are per sample, over the receiver noise's power."""

    seed: integer(0, 2**32 - 1) = 0
    # impulsive bursts (radar-like): pulses of pulse_width_us every pulse_period_us, in the dwells a
    # sweeping radar lights (pulse_dwell_fraction of them); off while pulse_width_us is 0
    pulse_width_us: real(0.0, 1e6) = 0.0
    pulse_period_us: real(1.0, 1e7) = 1000.0
    pulse_inr_db: real(-30.0, 80.0) = 30.0
    pulse_dwell_fraction: real(0.0, 1.0) = 1.0
    # a narrowband carrier: carrier_offset_hz from the beacon, drifting, on in carrier_duty of the dwells
    carrier_duty: real(0.0, 1.0) = 0.0
    carrier_offset_hz: real(-1e8, 1e8) = 50e3
    carrier_drift_hz_s: real(-1e6, 1e6) = 0.0
    carrier_inr_db: real(-60.0, 80.0) = 10.0
    # broadband steps: extra noise of step_inr_db, on for step_duty of each step_period_s
    step_duty: real(0.0, 1.0) = 0.0
    step_period_s: real(1.0, 86400.0) = 600.0
    step_inr_db: real(-30.0, 30.0) = 0.0
    # the receiver's gain drift (on the beacon and the noise alike): a ramp and a temperature-like cycle
    gain_ramp_db_per_h: real(-20.0, 20.0) = 0.0
    gain_cycle_db: real(0.0, 20.0) = 0.0
    gain_cycle_period_s: real(1.0, 86400.0) = 3600.0
    # scintillation of the beacon: intensity fluctuations of index m (sd over mean), correlated over scint_time_s
    scint_index: real(0.0, 1.0) = 0.0
    scint_time_s: real(0.01, 3600.0) = 10.0


@dataclass(frozen=True)
class SimConfig:
    noise_profile: Literal[NOISE_PROFILES] = "paper-additive"
    timing: Literal[TIMING_MODELS] = "paper"
    moving_period_s: real(0.0, 3600.0) = 10.0
    measuring_period_s: real(0.0, 3600.0) = 4.0
    moves_per_step: integer(1, 100) = 4
    dwells_per_step: integer(1, 100) = 4
    servo: Literal[tuple(SERVO_PRESETS)] = "table4"
    settle_s: real(0.0, 60.0) = 0.0  # servo timing: settling after each move
    # paper timing: a move longer than this on an axis is a slew at the axis rates
    paper_slew_deg: real(0.0, 180.0) = 5.0
    beamwidth_deg: real(1e-3, 90.0) = 2.0
    snr_acc: real(0.0, 1.0) = 0.95
    # The hydrogen line ([receiver] mode = "hi"): the target's profile (shared/physics/hi_line.py) and its strength.
    hi_profile: Literal["M33"] = "M33"  # the HI profile the target is given (hi_line.PROFILES)
    hi_line_to_noise: real(0.0, 1e4) = 10.0  # the profile's peak over the receiver noise (T_peak / T_sys), on axis
    pointing_error: real(0.0, 10.0) = 0.01  # Acc_ctr: deg (additive) or fraction (multiplicative)
    encoder_error: real(0.0, 10.0) = 0.001  # Acc_encoder: deg (additive) or fraction
    # index offset of axis 1 (X, or Az): the beam is off the encoder frame by it
    pointing_model_x_deg: real(-10.0, 10.0) = 0.0
    pointing_model_y_deg: real(-10.0, 10.0) = 0.0  # index offset of axis 2 (Y, or El)
    pointing: SimPointingConfig = field(default_factory=SimPointingConfig)  # [sim.pointing]: the other terms
    rfi: SimRfiConfig = field(default_factory=SimRfiConfig)  # [sim.rfi]: interference and receiver drift
    speed: real(0.0, 1e6) = 0.0  # pace the sim clock at N x real time; 0 = as fast as possible
    # model: the sim moves the dish; telemetry: a real mount does, and the sim reads where from the mount's telemetry
    # (sky and receiver only, on the wall clock)
    dish: Literal["model", "telemetry"] = "model"
    power_up_offset_deg: real(-10.0, 10.0) = 0.0  # the incremental encoders' error at power-up, until the mount homes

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
    """Build a config dataclass from a map: msgspec checks the types and ranges, then each section's
    own __post_init__ its cross-key rules; ConfigError names the section and key."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"[{where}] must be a table, got {type(data).__name__}")
    _refuse_unknown_keys(cls, data, where)
    try:
        obj = msgspec.convert(data, cls)
    except msgspec.ValidationError as exc:
        raise ConfigError(_config_error(exc, cls, where, data)) from None
    try:
        check_maps(obj, f"[{where}]")
    except SchemaError as exc:
        raise ConfigError(str(exc).replace(": field ", " field ", 1)) from None
    return obj


def _refuse_unknown_keys(cls: type, data: dict, where: str) -> None:
    hints = _hints(cls)
    unknown = sorted(str(k) for k in data if k not in hints)
    if unknown:
        raise ConfigError(f"[{where}]: unknown key(s) {', '.join(unknown)}; known: {', '.join(hints)}")
    for name, hint in hints.items():
        if dataclasses.is_dataclass(hint) and isinstance(data.get(name), dict):
            _refuse_unknown_keys(hint, data[name], f"{where}.{name}" if where else name)


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _config_error(exc: msgspec.ValidationError, cls: type, where: str, data: dict) -> str:
    """`[mount] key 'x_min_deg' = -100 is out of range [-90.0, 90.0]`, or a section's own text
    (its __post_init__ names its section)."""
    own = str(exc).split(" - at `$", 1)[0]
    if own.startswith("["):
        return own
    path, phrase = explain(exc, cls, data)
    missing = path.startswith("missing ")
    *sections, key = (path[8:] if missing else path).split(".")
    section = ".".join(([where] if where else []) + sections)
    if missing:
        return f"[{section}] missing field {key!r}"
    if not section:
        return f"[{key}] must be a table:{phrase}" if key else f"[{where}]{phrase}"
    return _clip(f"[{section}] field {key!r}{phrase}", 300)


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
