"""`beamlock passes`: when a target rises, culminates and sets over a site, and what each pass asks of
the mount (the cable-wrap side, the zenith keyhole, the soft limits), as `predict` and Gpredict list
them.  No bus: the sky is computed here (shared/physics/passes.py)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import re
import sys
import time
from pathlib import Path

from shared.config import ConfigError, MountConfig, SiteConfig
from services.flags import real
from shared.paths import VIEWER_TARGETS
from shared.physics import passes as pass_search
from shared.target_spec import TargetSpecError

MAX_HOURS = pass_search.MAX_WINDOW_S / 3600.0


def add_parser(sub) -> None:
    ps = sub.add_parser("passes", help="when a target is up over the site: AOS, TCA, LOS, maximum elevation, "
                                       "and the wrap and keyhole on the mount")
    ps.add_argument("--target", default=None,
                    help="a TLE file (with --name to pick a set), a scenario TOML (its target, site and mount), "
                         "a name in targets/satellites.toml, a catalogue source or a body (moon, sun, ...)")
    ps.add_argument("--name", default=None, help="the set to take from a TLE file (name or NORAD number)")
    ps.add_argument("--site", default=None, metavar="LAT,LON[,HEIGHT_M]",
                    help="where from (default: the scenario's site, else KMITL)")
    ps.add_argument("--start", default=None,
                    help="ISO date-time with offset, or 'now' (default: a scenario's start, else now)")
    ps.add_argument("--hours", type=real(0.0, MAX_HOURS, open_lo=True), default=None,
                    help=f"how far ahead to look (default: a scenario's window, else 24; at most {MAX_HOURS:g})")
    ps.add_argument("--min-el", type=real(-90.0, 90.0), default=None,
                    help="the elevation a pass is above (default: the site's elevation_limit_deg, 10)")
    ps.add_argument("--geometry", choices=("xy", "azel"), default=None,
                    help="the mount's axes (default: the scenario's [mount], else azel, as a rotator is)")
    ps.add_argument("--step", type=real(0.0, 3600.0, open_lo=True), default=None,
                    help="seconds between the search's samples (default 10 for a satellite, 60 otherwise)")
    ps.add_argument("--json", action="store_true", help="one JSON object: the site, the window and the passes")
    # A southern or western site starts with a minus: `--site -33.92,18.42` is a value, not an option
    # (argparse takes only a lone negative number for one).
    ps._negative_number_matcher = re.compile(r"^-\d*\.?\d+(,-?\d*\.?\d+)*$")
    ps.set_defaults(fn=cmd_passes)


def _site(text: str | None, base: SiteConfig) -> SiteConfig:
    if text is None:
        return base
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--site {text!r}: give LAT,LON or LAT,LON,HEIGHT_M in degrees and metres")
    lat, lon = values[:2]
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
        raise ConfigError(f"--site {text!r}: latitude must be in [-90, 90] and longitude in [-180, 360]")
    return dataclasses.replace(base, name="custom", lat_deg=lat, lon_deg=lon,
                               height_m=values[2] if len(values) == 3 else 0.0)


def _time(text: str) -> float:
    if text.strip() == "now":
        return float(math.floor(time.time()))
    try:
        when = dt.datetime.fromisoformat(text.strip())
    except ValueError:
        raise ConfigError(f"--start {text!r} is not an ISO date-time (e.g. 2026-03-15T12:00:00+00:00) or 'now'") from None
    if when.tzinfo is None:
        raise ConfigError(f"--start {text!r} needs a UTC offset (e.g. +00:00)")
    return when.timestamp()


def resolve(target: str | None, name: str | None):
    """(the target spec, the scenario if `target` is one, else None) from --target."""
    from shared.physics import astro
    from shared.physics.targets import tle_from_sets
    from shared.scenario import load_scenario

    if not target:
        raise ConfigError("--target is needed: a TLE file, a scenario, a name in targets/satellites.toml, "
                          "a catalogue source or a body")
    path = Path(target).expanduser()
    if path.suffix == ".toml" and path.is_file():
        scenario = load_scenario(path)
        return scenario.target, scenario
    if path.is_file():
        try:
            sets = astro.parse_tle_text(path.read_text(errors="replace"), str(path))
        except (OSError, ValueError) as exc:
            raise ConfigError(str(exc)) from None
        if name is None and len(sets) > 1:
            shown = ", ".join(repr(s.name or s.norad_id) for s in sets[:8])
            raise ConfigError(f"{path} has {len(sets)} element sets ({shown}{', ...' if len(sets) > 8 else ''}): "
                              "pick one with --name")
        want = name if name is not None else (sets[0].name or sets[0].norad_id)
        try:
            return tle_from_sets({"kind": "tle", "file": str(path), "name": want}, sets, str(path)), None
        except TargetSpecError as exc:
            raise ConfigError(str(exc)) from None
    if target.endswith((".toml", ".tle", ".txt")):
        raise ConfigError(f"no such file: {target}")
    listed = _listed(target)
    if listed is not None:
        return listed, None
    for kind, lookup in (("catalog", astro.lookup_source), ("body", astro.lookup_body)):
        try:
            lookup(target)
        except ValueError:
            continue
        return {"kind": kind, "name": target}, None
    raise ConfigError(f"unknown target {target!r}: not a file, not in {VIEWER_TARGETS.name}, not a catalogue "
                      f"source ({', '.join(astro.CATALOGUE)}) and not a body ({', '.join(astro.BODIES)})")


def _listed(name: str) -> dict | None:
    """The spec of a target in targets/satellites.toml (name case and spaces ignored), or None."""
    from viewer_svc.control import load_targets

    if not VIEWER_TARGETS.is_file():
        return None
    key = "".join(name.split()).casefold()
    for label, spec in load_targets(VIEWER_TARGETS, SiteConfig()).items():
        if "".join(label.split()).casefold() == key:
            return spec
    return None


def search(spec: dict, site: SiteConfig, mount: MountConfig, t_start: float, hours: float,
           min_el_deg: float, step_s: float | None = None) -> list[pass_search.Pass]:
    from shared.physics.targets import direct_azel, make_track

    if not (math.isfinite(hours) and 0.0 < hours <= MAX_HOURS):
        raise ConfigError(f"--hours must be in (0, {MAX_HOURS:g}], got {hours}")
    if not (math.isfinite(min_el_deg) and -90.0 <= min_el_deg < 90.0):
        raise ConfigError(f"--min-el must be in [-90, 90), got {min_el_deg}")
    if step_s is None:
        step_s = 10.0 if spec.get("kind") == "tle" else 60.0
    try:
        stale = make_track(spec, site).stale_warning(t_start)
        if stale:
            print(f"beamlock passes: warning: {stale}", file=sys.stderr)
        azel = direct_azel(spec, site)
        return pass_search.find_passes(azel, t_start, t_start + hours * 3600.0, min_el_deg, step_s=step_s,
                                       mount=mount)
    except TargetSpecError as exc:
        raise ConfigError(str(exc)) from None


def _utc(t: float, date: bool = True) -> str:
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S" if date else "%H:%M:%S")


def _duration(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    return f"{m // 60}h{m % 60:02d}m" if m >= 60 else f"{m}m{sec:02d}s"


def reach_text(p: pass_search.Pass, mount: MountConfig) -> str:
    """What the pass asks of the mount, in words: 'ok', or its keyhole gap, unwrap, time out of reach."""
    notes = []
    if p.keyhole_s:
        notes.append(f"keyhole {p.keyhole_s:.0f} s")
    if p.wrap is not None and p.wrap != "az":
        notes.append("unwrap needed" if p.wrap == "unwrap" else f"wrap {p.wrap}")
    if p.out_of_reach_s:
        notes.append(f"out of reach {p.out_of_reach_s:.0f} s")
    return ", ".join(notes) or "ok"


def cmd_passes(args) -> int:
    spec, scenario = resolve(args.target, args.name)
    site = _site(args.site, scenario.config.site if scenario else SiteConfig())
    mount = scenario.config.mount if scenario else MountConfig(geometry="azel")
    if args.geometry is not None and args.geometry != mount.geometry:
        mount = dataclasses.replace(mount, geometry=args.geometry)
    # A scenario's own window by default: its target may be defined only there (a random walk).
    t0 = _time(args.start) if args.start is not None else (scenario.t_start if scenario else _time("now"))
    hours = args.hours if args.hours is not None else (
        (scenario.t_end - t0) / 3600.0 if scenario and args.start is None else 24.0)
    args.hours = hours
    min_el = site.elevation_limit_deg if args.min_el is None else args.min_el
    found = search(spec, site, mount, t0, hours, min_el, args.step)
    label = spec.get("name") or spec.get("kind")
    if args.json:
        print(json.dumps({"target": label, "site": dataclasses.asdict(site), "geometry": mount.geometry,
                          "start_t": t0, "hours": args.hours, "min_el_deg": min_el,
                          "passes": [p.to_dict() for p in found]}))
        return 0
    print(f"{label}: passes above {min_el:g} deg over {site.name} ({site.lat_deg:.4f}, {site.lon_deg:.4f}), "
          f"{_utc(t0)} UTC + {_duration(hours * 3600.0)}, on an {'Az/El' if mount.geometry == 'azel' else 'X/Y'} mount")
    if not found:
        print("no pass in the window")
        return 0
    from beamlock.cli import print_table

    print_table(("AOS (UTC)", "TCA", "LOS", "length", "max el", "az AOS/TCA/LOS", "mount"),
                [(_utc(p.aos_t) + ("" if p.rises else " (up)"), _utc(p.tca_t, False),
                  _utc(p.los_t, False) + ("" if p.sets else " (up)"), _duration(p.duration_s),
                  f"{p.max_el_deg:.1f}", "/".join(f"{round(a) % 360}" for a in (p.aos_az_deg, p.tca_az_deg, p.los_az_deg)),
                  reach_text(p, mount)) for p in found])
    return 0
