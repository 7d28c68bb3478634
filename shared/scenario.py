"""Scenario files: one TOML file fully defines a run (docs/SCENARIOS.md).

    [scenario]  name, description, start, end (TOML datetimes with offset, or ISO strings),
                seed, score_from = "rise" | "track"
    [site] [mount] [receiver] [sim]   as in shared/config.py
    [target]    a target spec (shared/targets.py); a random walk gets t0, duration and
                seed from the scenario unless it sets them
    [agent]     what the tracker knows and how it starts (AgentConfig)
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shared.config import Config, ConfigError, SimConfig, build, load_config, read_toml, to_dict
from shared.schema import spec
from shared.targets import TargetSpecError, make_track


@dataclass(frozen=True)
class AgentConfig:
    knowledge: str = spec(choices=("ephemeris", "start"), default="ephemeris",
                          doc="ephemeris: the target's ephemeris is known; start: only where it starts")
    start_offset_x_deg: float = spec(-10.0, 10.0, default=0.0, doc="acquisition: first aim off the ephemeris")
    start_offset_y_deg: float = spec(-10.0, 10.0, default=0.0)
    scan_radius_deg: float = spec(0.0, 10.0, default=1.0)
    max_step_deg: float = spec(0.0, 10.0, default=1.0, doc="largest aim displacement per step and axis")
    park_dwell_s: float = spec(1.0, 3600.0, default=60.0, doc="dwell while waiting for the target to rise")
    acquire_steps: int = spec(0, 1000, default=3, doc="steps after rise counted as acquisition")


@dataclass(frozen=True)
class ScenarioMeta:
    name: str = "unnamed"
    description: str = ""
    start: Any = None
    end: Any = None
    seed: int = spec(0, 2**32 - 1, default=0)
    score_from: str = spec(choices=("rise", "track"), default="rise",
                           doc="rise: every step once the target is up, acquisition included; track: after acquisition")


@dataclass(frozen=True)
class Scenario:
    meta: ScenarioMeta
    config: Config
    target: dict
    agent: AgentConfig = field(default_factory=AgentConfig)
    t_start: float = 0.0
    t_end: float = 0.0
    source: str = ""

    @property
    def name(self) -> str:
        return self.meta.name

    @property
    def seed(self) -> int:
        return self.meta.seed

    @property
    def sim(self) -> SimConfig:
        return self.config.sim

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
        out = {"scenario": meta, "target": dict(self.target), "agent": to_dict(self.agent)}
        out.update(to_dict(self.config))
        return out


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat()


def _to_unix(value: Any, what: str) -> float:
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
    t1 = _to_unix(meta.end, "end")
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
    if target.get("kind") == "random_walk":
        target.setdefault("t0", t0)
        target.setdefault("duration_s", t1 - t0)
        target.setdefault("seed", meta.seed)
    try:
        make_track(target, config.site)  # validates the spec (sky sources build lazily)
    except TargetSpecError as exc:
        raise ConfigError(f"[target] {exc}") from None
    return Scenario(meta=meta, config=config, target=target, agent=agent, t_start=t0, t_end=t1,
                    source=source)


def load_scenario(path: str | Path, seed: int | None = None) -> Scenario:
    p = Path(path)
    try:
        scenario = from_dict(read_toml(p), source=str(p))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
    return scenario.with_seed(seed)


def replace_sim(scenario: Scenario, **changes) -> Scenario:
    """A copy with some [sim] values changed (used by tests and benchmarks)."""
    sim = dataclasses.replace(scenario.config.sim, **changes)
    return dataclasses.replace(scenario, config=dataclasses.replace(scenario.config, sim=sim))
