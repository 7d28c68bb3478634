"""Scenario files: one TOML file fully defines a run (docs/SCENARIOS.md).

    [scenario]  name, description, start, end (TOML datetimes with offset, or ISO strings),
                seed, score_from = "rise" | "track"
    [site] [mount] [receiver] [sim]   as in shared/config.py
    [target]    a target spec (shared/physics/targets.py); a random walk gets t0, duration and
                seed from the scenario unless it sets them
    [agent]     what the tracker knows and how it starts (AgentConfig); its `ephemeris`, a target
                spec, is what the tracker's ephemeris says when it differs from the truth [target]

A `tle` spec may name a `file` (relative to the scenario file): load_scenario reads it and puts the
set's line1/line2 in the spec, so the scenario that travels to other machines is self-contained.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from shared.config import Config, ConfigError, SimConfig, build, load_config, read_toml, to_dict
from shared.fields import Str, integer, mapping, real, text
from shared.physics.targets import TargetSpecError, make_track, tle_from_sets


POINTING_MODEL_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")


@dataclass(frozen=True)
class AgentConfig:
    # ephemeris: the target's ephemeris is known; start: only where it starts
    knowledge: Literal["ephemeris", "start"] = "ephemeris"
    start_offset_x_deg: real(-10.0, 10.0) = 0.0  # acquisition: first aim off the ephemeris
    start_offset_y_deg: real(-10.0, 10.0) = 0.0
    scan_radius_deg: real(0.0, 10.0) = 1.0
    max_step_deg: real(0.0, 10.0) = 1.0  # largest aim displacement per step and axis
    park_dwell_s: real(1.0, 3600.0) = 60.0  # dwell while waiting for the target to rise
    acquire_steps: integer(0, 1000) = 3  # steps after rise counted as acquisition
    record_iq: text(4096) = ""  # a directory on the SDR's host: every dwell's IQ as SigMF, <dir>/<session>.sigmf-*
    # the tracker's ephemeris, a target spec, when it differs from [target] (the truth) - a stale TLE, say; empty: the
    # tracker's ephemeris is [target]
    ephemeris: mapping(4096) = field(default_factory=dict)
    # a pointing model learned while tracking (agent_svc/pointing.py): the JSON file's name in the agent's sessions
    # folder; empty: off
    pointing_model: text(128) = ""
    # program track (agent_svc/frame.py): the dish follows the ephemeris and the policy steers an offset on it,
    # which max_step_deg limits per step; for targets that cross the sky fast (satellite passes). Needs the ephemeris.
    program_track: bool = False
    # the trackers doubt a dwell: one the receiver's RFI flags give a low quality is left out, conscan's level
    # follows a drifting gain and its fit drops a dwell far brighter than the beam allows (docs/ARCHITECTURE.md
    # "Interference"); false: every dwell taken at its word, as before
    doubt: bool = True

    def __post_init__(self) -> None:
        if self.program_track and self.knowledge != "ephemeris":
            raise ConfigError('[agent] program_track follows the ephemeris: it needs knowledge = "ephemeris"')
        # A name, never a path: the agent writes the file, and a scenario arrives over the bus.
        if self.pointing_model and not POINTING_MODEL_NAME.fullmatch(self.pointing_model):
            raise ConfigError(f"[agent] pointing_model = {self.pointing_model[:60]!r} must be a file name of letters, "
                              "digits, '_', '.' and '-' (not starting with '.'); it lives in the sessions folder")


@dataclass(frozen=True)
class ScenarioMeta:
    name: Str = "unnamed"
    description: Str = ""
    start: Any = None
    end: Any = None
    seed: integer(0, 2**32 - 1) = 0
    # rise: every step once the target is up, acquisition included; track: after acquisition
    score_from: Literal["rise", "track"] = "rise"


@dataclass(frozen=True)
class Scenario:
    meta: ScenarioMeta
    config: Config
    target: dict
    agent: AgentConfig = field(default_factory=AgentConfig)
    t_start: float = 0.0
    t_end: float = 0.0
    source: str = ""
    # One line each, for the user (stale TLE elements); recomputed on every load, so not compared.
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @property
    def name(self) -> str:
        return self.meta.name

    @property
    def seed(self) -> int:
        return self.meta.seed

    @property
    def sim(self) -> SimConfig:
        return self.config.sim

    @property
    def ephemeris_target(self) -> dict:
        """The target spec the tracker's ephemeris is computed from: [agent] ephemeris, else [target]."""
        return dict(self.agent.ephemeris) if self.agent.ephemeris else dict(self.target)

    def with_seed(self, seed: int | None) -> "Scenario":
        if seed is None:
            return self
        raw = self.to_dict()
        raw["scenario"]["seed"] = int(seed)
        if raw["target"].get("kind") == "random_walk" and "seed" in raw["target"]:
            raw["target"]["seed"] = int(seed)
        return from_dict(raw, source=self.source)

    def to_dict(self) -> dict:
        """A plain map (msgpack- and TOML-friendly) that from_dict reads back identically."""
        meta = to_dict(self.meta)
        meta["start"], meta["end"] = _iso(self.t_start), _iso(self.t_end)
        agent = to_dict(self.agent)
        for key in ("ephemeris", "pointing_model"):
            if not agent[key]:
                del agent[key]  # the default: left out, so the map is what it was before the key existed
        out = {"scenario": meta, "target": dict(self.target), "agent": agent}
        out.update(to_dict(self.config))
        return out


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat()


_UNITS_S = {"s": 1.0, "min": 60.0, "h": 3600.0, "d": 86400.0}


def _to_unix(value: Any, what: str, start: float | None = None) -> float:
    """A date-time with offset; or, for a live session on real hardware, `start = "now"` (when the
    scenario is loaded) and `end = "+30min"` (after the start: s, min, h or d)."""
    if isinstance(value, str) and value.strip() == "now":
        return float(math.floor(time.time()))  # whole seconds: the ISO form that travels reads back equal
    if isinstance(value, str) and value.strip().startswith("+") and start is not None:
        text = value.strip()[1:]
        unit = next((u for u in sorted(_UNITS_S, key=len, reverse=True) if text.endswith(u)), None)
        try:
            amount = float(text[: -len(unit)]) if unit else float("nan")
        except ValueError:
            amount = float("nan")
        if not (unit and math.isfinite(amount) and amount > 0):
            raise ConfigError(f"[scenario] {what} = {value!r}: a duration after the start is '+' with a number and "
                              f"a unit of {', '.join(_UNITS_S)} (e.g. '+30min')")
        return start + amount * _UNITS_S[unit]
    if isinstance(value, str):
        try:
            value = dt.datetime.fromisoformat(value)
        except ValueError:
            raise ConfigError(f"[scenario] {what} = {value!r} is not an ISO date-time") from None
    if isinstance(value, dt.datetime):
        if value.tzinfo is None:
            raise ConfigError(f"[scenario] {what} needs a UTC offset (e.g. 2025-08-21T20:00:00+07:00)")
        return value.timestamp()
    raise ConfigError(f"[scenario] {what} must be a date-time with offset, got {value!r}")


def from_dict(raw: dict, source: str = "") -> Scenario:
    if not isinstance(raw, dict):
        raise ConfigError("a scenario must be a table")
    known = {"scenario", "target", "agent", "site", "mount", "receiver", "sim"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    meta = build(ScenarioMeta, raw.get("scenario"), "scenario")
    t0 = _to_unix(meta.start, "start")
    t1 = _to_unix(meta.end, "end", start=t0)
    if t1 <= t0:
        raise ConfigError("[scenario] end must be after start")
    # Keep times in one form (ISO strings) so that a scenario read back from to_dict() is equal.
    meta = dataclasses.replace(meta, start=_iso(t0), end=_iso(t1))
    config = load_config(data={k: raw[k] for k in ("site", "mount", "receiver", "sim") if k in raw})
    agent = build(AgentConfig, raw.get("agent"), "agent")
    target = raw.get("target") or {}
    if not isinstance(target, dict):
        raise ConfigError(f"[target] must be a table (a target spec), got {type(target).__name__}")
    target = dict(target)
    if not target:
        raise ConfigError("[target] is missing: say what to track (see docs/SCENARIOS.md)")
    warnings = []
    target = _checked_target(target, "[target]", meta, t0, t1, config, warnings)
    if agent.ephemeris:
        agent = dataclasses.replace(agent, ephemeris=_checked_target(
            dict(agent.ephemeris), "[agent] ephemeris", meta, t0, t1, config, warnings))
    return Scenario(meta=meta, config=config, target=target, agent=agent, t_start=t0, t_end=t1,
                    source=source, warnings=tuple(warnings))


def _checked_target(target: dict, where: str, meta: ScenarioMeta, t0: float, t1: float, config: Config,
                    warnings: list[str]) -> dict:
    if target.get("kind") == "random_walk":
        target.setdefault("t0", t0)
        target.setdefault("duration_s", t1 - t0)
        target.setdefault("seed", meta.seed)
    try:
        track = make_track(target, config.site)  # validates the spec (sky sources build lazily)
    except TargetSpecError as exc:
        raise ConfigError(f"{where} {exc}") from None
    stale = track.stale_warning(t0)
    if stale:
        warnings.append(f"{where}: {stale}")
    return target


def resolve_target_files(spec: Any, base_dir: str | Path, where: str = "[target]") -> Any:
    """A `tle` spec naming a `file` (relative to base_dir) with the set's line1/line2 put in and the
    file left out; any other spec unchanged.  ConfigError (one line) for a missing or bad file."""
    if not isinstance(spec, dict) or spec.get("kind") != "tle" or "file" not in spec:
        return spec
    from shared.physics.astro import parse_tle_text

    name = spec["file"]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where} 'file' must be a file name, got {name!r}")
    path = Path(base_dir) / name
    try:
        text = path.read_text(errors="replace")
    except FileNotFoundError:
        raise ConfigError(f"{where} no such TLE file: {path}") from None
    except OSError as exc:
        raise ConfigError(f"{where} cannot read the TLE file {path}: {exc.strerror or exc}") from None
    try:
        return tle_from_sets(spec, parse_tle_text(text, str(path)), str(path))
    except (TargetSpecError, ValueError) as exc:
        raise ConfigError(f"{where} {exc}") from None


def load_scenario(path: str | Path, seed: int | None = None) -> Scenario:
    p = Path(path)
    try:
        raw = read_toml(p)
        # TLE files are named relative to the scenario file, and read here, where that file is.
        if isinstance(raw.get("target"), dict):
            raw["target"] = resolve_target_files(raw["target"], p.parent)
        if isinstance(raw.get("agent"), dict) and isinstance(raw["agent"].get("ephemeris"), dict):
            raw["agent"]["ephemeris"] = resolve_target_files(raw["agent"]["ephemeris"], p.parent,
                                                             "[agent] ephemeris")
        scenario = from_dict(raw, source=str(p))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
    return scenario.with_seed(seed)


def replace_sim(scenario: Scenario, **changes) -> Scenario:
    """A copy with some [sim] values changed (used by tests and benchmarks)."""
    sim = dataclasses.replace(scenario.config.sim, **changes)
    return dataclasses.replace(scenario, config=dataclasses.replace(scenario.config, sim=sim))


def replace_receiver(scenario: Scenario, **changes) -> Scenario:
    """A copy with some [receiver] values changed (benchmarks: the same scenario at another peak SNR)."""
    receiver = dataclasses.replace(scenario.config.receiver, **changes)
    return dataclasses.replace(scenario, config=dataclasses.replace(scenario.config, receiver=receiver))
