"""Passes of a target over a site: when it rises above an elevation, culminates and sets, and
what its path asks of a mount (the cable wrap, the zenith keyhole, the soft limits).

The search samples the elevation on a grid (`step_s`: a pass shorter than that can be missed,
as in `predict` and Gpredict), then refines each rise and set and each culmination by sampling
ever closer, to `tol_s`.  The path through a pass is then sampled at least once a
second to price it on the mount: an Az/El mount's azimuth must turn at 1/cos(El) times the sky
rate across the elevation, so near the zenith it may need more than its axis can give (the
keyhole gap), and its azimuth must stay within the cable wrap for the whole pass.

Pure functions of a vectorised `azel(times) -> (az_deg, el_deg)`: the CLI (`beamlock passes`)
computes the sky with shared/physics/astro.py directly, not through a track's interpolation grid.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from shared.physics import coords

AzElFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
MAX_WINDOW_S = 14 * 86400.0  # a search spans at most two weeks (elements are stale by then)
MAX_PATH_POINTS = 20_000  # samples of one pass's path for its mount figures


@dataclass(frozen=True)
class Pass:
    """One pass above `min_el_deg`; times are unix seconds, angles degrees (azimuth in [0, 360))."""

    aos_t: float
    tca_t: float
    los_t: float
    max_el_deg: float
    aos_az_deg: float
    tca_az_deg: float
    los_az_deg: float
    max_az_rate_deg_s: float  # the fastest the azimuth turns during the pass
    # The mount's side; None where no mount was given.
    keyhole_s: float | None = None  # Az/El: seconds in the keyhole or needing more azimuth rate than the axis has
    wrap: str | None = None         # Az/El: "az" or "az+360" (the wrap side that needs no unwrap), or "unwrap"
    wrap_turns: tuple[tuple[int, bool], ...] | None = None  # Az/El: every such side (k, flipped): azimuth + k x 360 deg
    # (+ 180 over the top)
    out_of_reach_s: float | None = None  # seconds the path is outside the mount's limits (X/Y or Az/El)
    keyhole_spans: tuple[tuple[float, float], ...] = ()  # Az/El: the (start, end) of each part of the keyhole gap
    # Az/El: the shortest time the dish must leave the path to get across each span at its axis rates
    # (leave it, slew, meet it again), summed over the spans, and when to leave and meet for each
    keyhole_min_gap_s: float | None = None
    keyhole_crossings: tuple[tuple[float, float], ...] = ()
    rises: bool = True  # False: it was already up when the window began (aos_t is the window's start)
    sets: bool = True   # False: still up when the window ended (los_t is the window's end)

    @property
    def duration_s(self) -> float:
        return self.los_t - self.aos_t

    def to_dict(self) -> dict:
        return {**asdict(self), "duration_s": self.duration_s}


_PROBES = 64  # times one refinement call samples: each call narrows an interval 63-fold


def _crossing(azel: AzElFunction, lo: float, hi: float, min_el: float, tol_s: float) -> float:
    """The time in [lo, hi] where the elevation crosses min_el (one side below, the other at or above):
    sampled, not bisected, as astropy costs ~4 ms a call whatever its length."""
    while hi - lo > tol_s:
        t = np.linspace(lo, hi, _PROBES)
        up = np.asarray(azel(t)[1]) >= min_el
        i = int(np.flatnonzero(up != up[0])[0]) if np.any(up != up[0]) else _PROBES - 1
        lo, hi = float(t[i - 1]), float(t[i])
    return 0.5 * (lo + hi)


def _culmination(azel: AzElFunction, lo: float, hi: float, tol_s: float) -> tuple[float, float]:
    """(time, elevation) of the highest elevation in [lo, hi] (one peak inside), sampled ever closer."""
    while True:
        t = np.linspace(lo, hi, _PROBES)
        el = np.asarray(azel(t)[1], dtype=float)
        k = int(np.argmax(el))
        if hi - lo <= tol_s:
            return float(t[k]), float(el[k])
        lo, hi = float(t[max(k - 1, 0)]), float(t[min(k + 1, _PROBES - 1)])


def find_passes(azel: AzElFunction, t_start: float, t_end: float, min_el_deg: float = 0.0,
                step_s: float = 10.0, tol_s: float = 0.1, mount=None) -> list[Pass]:
    """Every pass above min_el_deg in [t_start, t_end], in time order; `mount` (a
    shared.config.MountConfig) adds what each pass asks of it.  ValueError for a bad window."""
    for name, v in (("t_start", t_start), ("t_end", t_end), ("min_el_deg", min_el_deg), ("step_s", step_s)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
    if not t_start < t_end <= t_start + MAX_WINDOW_S:
        raise ValueError(f"the window must end after it starts and span at most {MAX_WINDOW_S / 86400:g} days")
    if not 0.1 <= step_s <= 3600.0 or not 1e-3 <= tol_s <= step_s:
        raise ValueError(f"step_s must be in [0.1, 3600] and tol_s in [0.001, step_s], got {step_s}, {tol_s}")
    if not -90.0 <= min_el_deg < 90.0:
        raise ValueError(f"min_el_deg must be in [-90, 90), got {min_el_deg}")
    grid = np.append(np.arange(t_start, t_end, step_s), t_end)
    up = np.asarray(azel(grid)[1]) >= min_el_deg
    edges = np.flatnonzero(np.diff(up.astype(np.int8)))  # up[i] != up[i + 1]
    # Runs of `up` samples: [first, last] grid indices.
    starts = ([0] if up[0] else []) + [int(i) + 1 for i in edges if not up[i]]
    ends = [int(i) for i in edges if up[i]] + ([len(grid) - 1] if up[-1] else [])
    passes = []
    for first, last in zip(starts, ends):
        rises, sets = first > 0, last < len(grid) - 1
        aos = _crossing(azel, grid[first - 1], grid[first], min_el_deg, tol_s) if rises else float(t_start)
        los = _crossing(azel, grid[last], grid[last + 1], min_el_deg, tol_s) if sets else float(t_end)
        passes.append(_describe(azel, aos, los, min_el_deg, tol_s, mount, rises, sets))
    return passes


def _describe(azel: AzElFunction, aos: float, los: float, min_el: float, tol_s: float, mount,
              rises: bool, sets: bool) -> Pass:
    n = int(min(MAX_PATH_POINTS, max(200, math.ceil(los - aos) + 1)))
    t = np.linspace(aos, los, n)
    az, el = (np.asarray(a, dtype=float) for a in azel(t))
    k = int(np.argmax(el))
    tca, tca_el = _culmination(azel, t[max(k - 1, 0)], t[min(k + 1, n - 1)], tol_s)
    tca_az = float(np.asarray(azel(np.array([tca]))[0])[0])
    az_path = np.degrees(np.unwrap(np.radians(az)))  # continuous through north
    az_rate = np.abs(np.diff(az_path)) / np.diff(t) if n > 1 else np.zeros(0)
    figures = dict(aos_t=aos, tca_t=tca, los_t=los, max_el_deg=max(tca_el, float(el[k])),
                   aos_az_deg=float(az[0] % 360.0), tca_az_deg=tca_az % 360.0, los_az_deg=float(az[-1] % 360.0),
                   max_az_rate_deg_s=float(az_rate.max()) if az_rate.size else 0.0, rises=rises, sets=sets)
    if mount is not None:
        figures.update(_on_mount(mount, t, az_path, el, az_rate))
        if mount.geometry == "azel":
            crossings = tuple(_crossing_plan(azel, a, b, aos, los, mount) for a, b in figures["keyhole_spans"])
            figures["keyhole_crossings"] = crossings
            figures["keyhole_min_gap_s"] = sum(t2 - t1 for t1, t2 in crossings)
    return Pass(**figures)


def _crossing_plan(azel: AzElFunction, a: float, b: float, aos: float, los: float, mount,
                   step_s: float = 5.0) -> tuple[float, float]:
    """The shortest (t1, t2) around the span [a, b] over which the axes can go from the path at t1
    to the path at t2 at their rates: when to leave the target and where to meet it again, the
    least time out of the beam that crossing costs (with a beam wider than the azimuth's lag near
    the zenith, turning early could shorten it)."""
    reach = 180.0 / min(mount.rate_az_deg_s, mount.rate_el_deg_s)  # the longest way round, at the slower rate
    t = np.arange(max(aos, a - reach), min(los, b + reach) + step_s, step_s)
    az, el = (np.asarray(v, dtype=float) for v in azel(t))
    az = np.degrees(np.unwrap(np.radians(az)))
    before, after = np.flatnonzero(t <= a), np.flatnonzero(t >= b)
    if before.size == 0 or after.size == 0:
        return float(a), float(b)
    dt = t[after][None, :] - t[before][:, None]
    need = np.maximum(np.abs(az[after][None, :] - az[before][:, None]) / mount.rate_az_deg_s,
                      np.abs(el[after][None, :] - el[before][:, None]) / mount.rate_el_deg_s)
    gaps = np.where(need <= dt, dt, np.inf)
    i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    if not math.isfinite(float(gaps[i, j])):
        return float(t[0]), float(t[-1])
    return float(t[before][i]), float(t[after][j])


def _on_mount(mount, t: np.ndarray, az_path: np.ndarray, el: np.ndarray, az_rate: np.ndarray) -> dict:
    """What a pass's path asks of a mount: seconds out of its reach; on an Az/El mount, the keyhole
    gap and the cable-wrap side that needs no unwrap."""
    dt = np.diff(t)
    mid = lambda mask: float(np.sum(dt[(mask[:-1] | mask[1:])]))  # seconds of the intervals touching a flagged sample
    if mount.geometry != "azel":
        x, y = coords.azel_to_xy(az_path, el)
        outside = (x < mount.x_min_deg) | (x > mount.x_max_deg) | (y < mount.y_min_deg) | (y > mount.y_max_deg)
        return dict(out_of_reach_s=mid(outside))
    in_keyhole = el > 90.0 - mount.keyhole_deg
    too_fast = np.zeros_like(in_keyhole)
    too_fast[1:] |= az_rate > mount.rate_az_deg_s  # over the top or not, the azimuth turns as the target's does
    outside = (el < mount.el_min_deg) | (el > mount.el_max_deg)
    turns = wrap_turns(mount, az_path, el)
    wrap = next((wrap_name(*side) for side in sorted(turns, key=lambda s: (s[1], abs(s[0]), -s[0]))), "unwrap")
    return dict(keyhole_s=mid(in_keyhole | too_fast), wrap=wrap, wrap_turns=tuple(turns), out_of_reach_s=mid(outside),
                keyhole_spans=_spans(t, in_keyhole | too_fast))


Side = tuple[int, bool]  # a turn k of the cable wrap, and whether over the top (flipped)


def wrap_name(k: int, flip: bool) -> str:
    """A side's name, as `beamlock passes` shows it: "az", "az+360", "flip-360", ..."""
    return ("flip" if flip else "az") + (f"{360 * k:+d}" if k else "")


def wrap_turns(mount, az_deg: np.ndarray, el_deg: np.ndarray | None = None) -> list[Side]:
    """The sides of the cable wrap that hold the whole path (az_deg, el_deg: sampled in time order,
    any turn) without an unwrap: each a turn k (the path's azimuths, read from [0, 360) at its
    start, plus k x 360 deg) and, on a rotator whose elevation runs past 90 deg, whether over the top
    (azimuth + 180 deg, elevation 180 - El: Gpredict's flip mode, which takes a pass through the
    wrap's stop round the other way)."""
    path = np.degrees(np.unwrap(np.radians(np.asarray(az_deg, dtype=float))))  # continuous through north
    flips = [False]
    if el_deg is not None and mount.el_max_deg > 90.0 and 180.0 - float(np.min(el_deg)) <= mount.el_max_deg:
        flips.append(True)
    sides = []
    for flip in flips:
        side_path = path + (180.0 if flip else 0.0)
        base = side_path - 360.0 * math.floor(side_path[0] / 360.0)  # starts in [0, 360)
        low, high = float(base.min()), float(base.max())
        sides += [(k, flip) for k in range(-2, 3) if mount.az_min_deg <= low + 360.0 * k and high + 360.0 * k <= mount.az_max_deg]
    return sides


def turn_az(az_deg: float, sides, near_az_deg: float | None = None) -> float | None:
    """The mount azimuth of az_deg on one of the wrap's sides (wrap_turns): not over the top where
    one such side holds the path, and of two, the one nearer near_az_deg (the shorter slew); None
    where there is none (no side holds the path: the mount then takes the turn nearest the dish,
    and unwraps on the way).  The azimuth names the side: over the top it is 180 deg round."""
    if not sides:
        return None
    upright = [s for s in sides if not s[1]] or list(sides)
    ref = near_az_deg if near_az_deg is not None and math.isfinite(near_az_deg) else -math.inf
    return min(((az_deg + (180.0 if flip else 0.0)) % 360.0 + 360.0 * k for k, flip in upright),
               key=lambda a: (abs(a - ref), a))


def _spans(t: np.ndarray, flagged: np.ndarray) -> tuple[tuple[float, float], ...]:
    """The (start, end) times of each run of flagged samples, widened to the samples around it."""
    if not flagged.any():
        return ()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flagged.astype(np.int8), [0]])))
    return tuple((float(t[max(a - 1, 0)]), float(t[min(b, len(t) - 1)])) for a, b in zip(edges[::2], edges[1::2]))
