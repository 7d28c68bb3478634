"""Where a target is over time: the one model both the simulator (truth) and the
ephemeris service (knowledge) evaluate.

A target is described by a plain map (a *target spec*) so it can travel in a
message or sit in a scenario file; shared/target_spec.py declares each kind's keys
and their limits (a tagged union on `kind`), and make_track checks a spec there:

    {"kind": "catalog", "name": "M33"}
    {"kind": "radec", "ra_deg": 23.458, "dec_deg": 30.66, "name": "my source"}
    {"kind": "fixed", "az_deg": 125.0, "el_deg": 63.0}         (or x_deg / y_deg)
    {"kind": "tle", "name": "THAICOM 4", "line1": "...", "line2": "...", "max_age_days": 14}
    {"kind": "tle", "file": "geo.tle", "name": "THAICOM 4"}    (only where a file is loaded: see below)
    {"kind": "body", "name": "moon"}                            (the Sun, the Moon, the planets)
    {"kind": "random_walk", "x0_deg": 10, "y0_deg": 20, "sigma_v_deg_s": 0.01,
     "tau_s": 600, "max_speed_deg_s": 0.05, "seed": 1, "t0": <unix>, "duration_s": 14400}

Sky sources are computed with astropy on a grid and interpolated (vectorised
transforms cost ~74 us a time, a scalar one ~4 ms); the random walk is a
per-axis Ornstein-Uhlenbeck velocity integrated on a 1 s grid from its seed,
so anyone holding the spec computes the same path.

Specs travel in messages to services on other machines, so a spec naming a TLE
file is resolved into its line1/line2 where the scenario or target list is loaded
(shared/scenario.py `resolve_target_files`, relative to that file); make_track
refuses a spec that still names a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.config import SiteConfig
from shared.physics import astro, coords, random_walk  # astro imports astropy only where it computes
from shared.target_spec import Body, Catalog, Fixed, RaDec, RandomWalk, TargetSpecError, Tle, parse_target

GRID_S = 30.0  # interpolation grid of sky sources; the error is < 1e-6 deg at sidereal rates
# A satellite below a few thousand km crosses the sky in minutes (an ISS-class pass turns ~1 deg/s
# overhead): on the 30 s grid its interpolated position is 1.2 deg off at culmination, on a 1 s grid
# 0.0013 deg (tests/test_passes.py).  Elements of more than FAST_REVS_PER_DAY get the fine grid.
FAST_GRID_S = 1.0
FAST_REVS_PER_DAY = 2.5
# One request may ask for a span of times this long at most: the grid costs ~44 us a point, and a
# hostile or mistaken query over years would tie up the service (and its memory) for minutes.
MAX_REQUEST_SPAN_S = 7 * 86400.0


@dataclass
class TargetTrack:
    """A target's path: X/Y (and Az/El, RA/Dec where defined) at any time."""

    name: str
    kind: str
    site: SiteConfig
    _times: np.ndarray | None = None  # grid, for interpolated kinds
    _enu: np.ndarray | None = None    # unit vectors on the grid
    _fixed_enu: np.ndarray | None = None
    ra_dec: tuple[float, float] | None = None
    _grid_builder: object = None
    tle_epoch: float | None = None     # unix time of a TLE's epoch
    max_age_days: float | None = None  # a TLE's elements are stale past this age
    grid_s: float = GRID_S             # the interpolation grid's spacing

    def __post_init__(self) -> None:
        self._set_grid(self._times, self._enu)

    def _set_grid(self, times: np.ndarray | None, enu: np.ndarray | None) -> None:
        # Column-major, so np.interp reads each axis in place: a column of a row-major (n, 3) grid
        # is strided, and np.interp copies it whole on every lookup, O(grid) a call (a random walk's
        # 1 s grid made each simulated dwell cost more the longer the session).
        self._times, self._enu = times, None if enu is None else np.asfortranarray(enu)

    def stale_warning(self, t: float) -> str | None:
        """One line when a TLE's elements are more than max_age_days from time t, else None."""
        if self.tle_epoch is None or self.max_age_days is None:
            return None
        age = (t - self.tle_epoch) / 86400.0
        if abs(age) <= self.max_age_days:
            return None
        when = "old" if age > 0 else "ahead of the time they are used"
        return (f"TLE {self.name!r}: elements of {utc_minute(self.tle_epoch)} are {abs(age):.1f} days {when} at "
                f"{utc_minute(t)} (max_age_days {self.max_age_days:g}); expect pointing errors, get newer elements")

    def enu(self, times) -> np.ndarray:
        t = np.atleast_1d(np.asarray(times, dtype=float))
        if self._fixed_enu is not None:
            return np.broadcast_to(self._fixed_enu, t.shape + (3,)).copy()
        self._ensure_grid(t)
        v = np.stack([np.interp(t, self._times, self._enu[:, i]) for i in range(3)], axis=-1)
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def _ensure_grid(self, t: np.ndarray) -> None:
        lo, hi = float(t.min()), float(t.max())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise TargetSpecError(f"target {self.name!r}: times must be finite")
        if self._times is not None and self._times[0] <= lo and hi <= self._times[-1]:
            return
        if self._grid_builder is None:
            raise TargetSpecError(f"target {self.name!r}: time {lo if self._times is None or lo < self._times[0] else hi}"
                                  " is outside its defined span")
        if hi - lo > MAX_REQUEST_SPAN_S:
            raise TargetSpecError(f"target {self.name!r}: the times asked span {(hi - lo) / 86400:.3g} days; at most "
                                  f"{MAX_REQUEST_SPAN_S / 86400:g} days in one request")
        # Extend to cover the request, with margin so a session builds it once (a fine grid: a few
        # times; each point costs the same); only the new part is computed.  Far from the grid
        # (another day), start a new one rather than fill the gap.
        step = self.grid_s
        scale = step / GRID_S
        start = math.floor((lo - max(120.0, 3600.0 * scale)) / step) * step
        end = math.ceil((hi + max(720.0, 6 * 3600.0 * scale)) / step) * step
        old = self._times
        if old is None or start > old[-1] + 86400.0 or end < old[0] - 86400.0:
            grid = np.arange(start, end + step, step)
            self._check_grid(grid, lo, hi)
            self._set_grid(grid, self._grid_builder(grid))
            return
        before = np.arange(start, old[0], step) if start < old[0] else np.empty(0)
        after = old[-1] + step * np.arange(1, int(round((end - old[-1]) / step)) + 1) if end > old[-1] else np.empty(0)
        parts_t, parts_enu = [old], [self._enu]
        if before.size:
            parts_t.insert(0, before)
            parts_enu.insert(0, self._grid_builder(before))
        if after.size:
            parts_t.append(after)
            parts_enu.append(self._grid_builder(after))
        grid = np.concatenate(parts_t)
        self._check_grid(grid, lo, hi)
        self._set_grid(grid, np.concatenate(parts_enu))

    def _check_grid(self, grid: np.ndarray, lo: float, hi: float) -> None:
        """A grid about to be stored must cover [lo, hi] at its step: far out, float seconds are too
        coarse for one (np.arange gives nothing), and a grid stored broken would fail every later
        query of this track.  Checked before anything is stored, so a refused query changes nothing."""
        ok = grid.size >= 2 and grid[0] <= lo and hi <= grid[-1] and bool(np.all(np.diff(grid) > 0))
        if not ok:
            raise TargetSpecError(f"target {self.name!r}: times {lo!r} to {hi!r} are beyond what its "
                                  f"{self.grid_s:g} s grid can hold")

    def xy(self, times) -> tuple[np.ndarray, np.ndarray]:
        return coords.enu_to_xy(self.enu(times))

    def azel(self, times) -> tuple[np.ndarray, np.ndarray]:
        return coords.enu_to_azel(self.enu(times))

    def xy_at(self, t: float) -> tuple[float, float]:
        x, y = self.xy([t])
        return float(x[0]), float(y[0])


def direct_azel(spec: dict, site: SiteConfig):
    """Az/El (deg) of a target at any times, computed for each time (no interpolation grid): what
    shared/physics/passes.py searches.  TargetSpecError as make_track."""
    track = make_track(spec, site)
    if track._grid_builder is None:  # a fixed direction or a random walk: its track is exact
        return track.azel
    return lambda times: coords.enu_to_azel(track._grid_builder(np.asarray(times, dtype=float)))


def utc_minute(t: float) -> str:
    """A unix time as 'YYYY-MM-DD HH:MM UTC', for messages (one far beyond the calendar says so)."""
    import datetime as dt

    try:
        return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    except (OverflowError, OSError, ValueError):
        return "beyond the calendar"


def tle_from_sets(spec: dict, sets, source: str) -> dict:
    """A `tle` spec naming `file` made self-contained: the set whose name (case and spaces ignored) or
    NORAD number is spec["name"], as line1/line2, the newest if the file has several; `sets` are the
    file's (shared.physics.astro.parse_tle_text).  TargetSpecError lists some of the names the file has."""
    want = spec.get("name")
    if not isinstance(want, str) or not want.strip():
        raise TargetSpecError(f"target 'tle': 'file' needs a 'name' to pick the set from {source}")
    key = "".join(want.split()).casefold()
    found = [s for s in sets if "".join(s.name.split()).casefold() == key or s.norad_id == want.strip()]
    if not found:
        names = [s.name or s.norad_id for s in sets]
        some = ", ".join(repr(n) for n in names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")
        raise TargetSpecError(f"target 'tle': no set named {want!r} in {source}; it has {some}")
    best = max(found, key=lambda s: astro.tle_epoch_unix(s.line1))
    out = {k: v for k, v in spec.items() if k != "file"}
    out.update(name=best.name or want.strip(), line1=best.line1, line2=best.line2)
    return out


def _sky_grid_builder(site: SiteConfig, compute_azel):
    def build(grid: np.ndarray) -> np.ndarray:
        az, el = compute_azel(grid, site)
        return coords.azel_to_enu(az, el)
    return build


def random_walk_xy(spec: dict | RandomWalk) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The seeded random-walk path on its 1 s grid: (times, x, y)."""
    walk = spec if isinstance(spec, RandomWalk) else parse_target(spec)
    if not isinstance(walk, RandomWalk):
        raise TargetSpecError(f"target {walk.kind!r} is not a random walk")
    x0, y0, sigma, vmax, bound = walk.x0_deg, walk.y0_deg, walk.sigma_v_deg_s, walk.max_speed_deg_s, walk.bound_deg
    duration, tau, t0, seed = walk.duration_s, walk.tau_s, walk.t0, walk.seed
    dt = 1.0
    n = int(math.ceil(duration / dt)) + 3600  # an hour past the end: sessions overrun by a step
    rng = np.random.default_rng(seed)
    a, a_home, kick_sd = (float(c) for c in random_walk.coefficients(dt, tau))
    kicks = rng.standard_normal((n, 2)) * sigma * kick_sd
    v0 = rng.standard_normal(2) * sigma
    axes = []
    for k in range(2):  # a sequence over time, so an axis at a time in plain floats
        p, v = float((x0, y0)[k]), float(v0[k])
        path = [p]
        for kick in kicks[1:, k].tolist():
            p, v = random_walk.step(p, v, kick, a, a_home, dt, vmax, bound)
            path.append(p)
        axes.append(np.asarray(path))
    times = t0 + dt * np.arange(n)
    return times, axes[0], axes[1]


def make_track(spec: dict, site: SiteConfig) -> TargetTrack:
    """Build a target's path from its spec; raises TargetSpecError naming the problem."""
    target = parse_target(spec)
    kind, name = target.kind, target.label
    if isinstance(target, (Catalog, RaDec)):
        if isinstance(target, Catalog):
            try:
                src = astro.lookup_source(target.name)
            except ValueError as exc:
                raise TargetSpecError(str(exc)) from None
            ra, dec, name = src.ra_deg, src.dec_deg, src.name
        else:
            ra, dec = target.ra_deg, target.dec_deg

        def azel(grid, s, ra=ra, dec=dec):
            return astro.radec_to_azel(ra, dec, grid, s.lat_deg, s.lon_deg, s.height_m)

        return TargetTrack(name, kind, site, ra_dec=(ra, dec), _grid_builder=_sky_grid_builder(site, azel))
    if isinstance(target, Tle):
        if target.file is not None:
            raise TargetSpecError(f"target 'tle': 'file' = {target.file[:80]!r} is read where the scenario "
                                  "or target list is loaded, and this spec was not (give line1 and line2)")
        if target.line1 is None or target.line2 is None:
            raise TargetSpecError("target 'tle': 'line1' and 'line2' must be strings")
        try:
            l1, l2 = astro.check_tle(target.line1, target.line2)
        except ValueError as exc:
            raise TargetSpecError(f"target 'tle': {exc}") from None

        def azel(grid, s):
            try:
                return astro.tle_to_azel(l1, l2, grid, s.lat_deg, s.lon_deg, s.height_m)
            except ValueError as exc:  # sgp4 cannot propagate these elements to these times
                raise TargetSpecError(f"target {name!r}: {exc}") from None

        fast = astro.tle_revs_per_day(l2) > FAST_REVS_PER_DAY
        return TargetTrack(name, kind, site, _grid_builder=_sky_grid_builder(site, azel),
                           tle_epoch=astro.tle_epoch_unix(l1), max_age_days=target.max_age_days,
                           grid_s=FAST_GRID_S if fast else GRID_S)
    if isinstance(target, Body):
        try:
            body = astro.lookup_body(target.name)
        except ValueError as exc:
            raise TargetSpecError(f"target 'body': {exc}") from None

        def azel(grid, s, body=body):
            return astro.body_to_azel(body, grid, s.lat_deg, s.lon_deg, s.height_m)

        return TargetTrack(body.capitalize(), kind, site, _grid_builder=_sky_grid_builder(site, azel))
    if isinstance(target, Fixed):
        if target.az_deg is not None:
            v = coords.azel_to_enu(target.az_deg, target.el_deg)
        else:
            v = coords.xy_to_enu(target.x_deg, target.y_deg)
        return TargetTrack(name, kind, site, _fixed_enu=np.asarray(v))
    times, x, y = random_walk_xy(target)
    return TargetTrack(name, kind, site, _times=times, _enu=coords.xy_to_enu(x, y))
