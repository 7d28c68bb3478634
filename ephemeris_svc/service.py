"""ephemeris_svc on the bus: where a target is at given times."""

from __future__ import annotations

import json
import logging
import time
from collections import OrderedDict
from typing import Callable

import numpy as np

from services.runtime import ServiceRuntime
from shared.physics import coords
from shared.config import ConfigError, SiteConfig, build
from shared.protocol.messages import Position, PositionQuery, Reply
from shared.fields import QUERY_WINDOW_S, QUERY_WINDOW_YEARS
from shared.physics.targets import TargetSpecError, TargetTrack, make_track, utc_minute

log = logging.getLogger(__name__)


class Ephemeris:
    """The network-free core: target spec + times -> positions (tracks cached by spec)."""

    def __init__(self, site: SiteConfig, cache_size: int = 32, clock: Callable[[], float] = time.time):
        self.site = site
        self.clock = clock
        self._cache: OrderedDict[str, TargetTrack] = OrderedDict()
        self.cache_size = cache_size
        self.queries = 0
        self.warnings: list[str] = []  # stale TLE elements, once per track: logged and in the state
        self._warned: set[tuple] = set()  # (name, epoch) of the element sets warned about

    def track(self, spec: dict, site: SiteConfig) -> tuple[str, TargetTrack]:
        """The cached track of spec at site (its cache key too), or a new one, not cached yet: the
        caller stores it (keep) once its query has been answered."""
        key = json.dumps([spec, site.__dict__], sort_keys=True, default=str)
        tr = self._cache.get(key)
        return key, tr if tr is not None else make_track(spec, site)

    def keep(self, key: str, tr: TargetTrack) -> None:
        self._cache[key] = tr
        self._cache.move_to_end(key)
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)

    def check_times(self, t: np.ndarray) -> None:
        now = self.clock()
        lo, hi = float(t.min()), float(t.max())
        if lo < now - QUERY_WINDOW_S or hi > now + QUERY_WINDOW_S:
            bad = lo if lo < now - QUERY_WINDOW_S else hi
            raise TargetSpecError(f"time {bad!r} ({utc_minute(bad)}) is more than {QUERY_WINDOW_YEARS} years from "
                                  f"this service's clock ({utc_minute(now)}): it answers for times between "
                                  f"{utc_minute(now - QUERY_WINDOW_S)} and {utc_minute(now + QUERY_WINDOW_S)}")

    def position(self, q: PositionQuery) -> Position:
        """The answer, computed before anything is kept: a refused or failed query changes no cache."""
        site = build(SiteConfig, q.site, "site") if q.site else self.site
        t = np.asarray(q.times, dtype=float)
        self.check_times(t)
        key, tr = self.track(q.target, site)
        enu = tr.enu(t)
        x, y = coords.enu_to_xy(enu)
        az, el = coords.enu_to_azel(enu)
        ra_dec = tr.ra_dec
        answer = Position(target=tr.name, times=t.tolist(),
                          ra_deg=[ra_dec[0]] * len(t) if ra_dec else None,
                          dec_deg=[ra_dec[1]] * len(t) if ra_dec else None,
                          az_deg=az.tolist(), el_deg=el.tolist(), x_deg=x.tolist(), y_deg=y.tolist(),
                          above_limit=(el >= site.elevation_limit_deg).tolist(),
                          el_limit_deg=site.elevation_limit_deg)
        self.keep(key, tr)
        self.queries += 1
        self._warn_once(tr, float(t.min()))
        return answer

    def _warn_once(self, tr: TargetTrack, t: float | None) -> None:
        key = (tr.name, tr.tle_epoch)
        if t is None or tr.tle_epoch is None or key in self._warned:
            return
        stale = tr.stale_warning(t)
        if stale:
            self._warned.add(key)
            self.warnings = (self.warnings + [stale])[-8:]
            log.warning("%s", stale)


class EphemerisService:
    def __init__(self, rt: ServiceRuntime, config):
        self.core = Ephemeris(config.site)
        rt.bus.serve(rt.keys.query("ephemeris", "position"), self.on_position, rt.worker)

    def on_position(self, parts, env, q: PositionQuery):
        try:
            return self.core.position(q)
        except (TargetSpecError, ConfigError) as exc:
            return Reply(accepted=False, reason=str(exc))

    def state(self) -> dict:
        return {"site": self.core.site.name, "queries": self.core.queries, "cached_targets": len(self.core._cache),
                "warnings": list(self.core.warnings)}

    def close(self) -> None:
        pass


def build_service(rt: ServiceRuntime, config) -> EphemerisService:
    return EphemerisService(rt, config)
