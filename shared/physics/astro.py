"""Where sky sources are, computed offline.

Az is measured from north through east, El from the horizon, degrees, without
refraction (the mount convention is in :mod:`shared.physics.coords`).  Times are unix
seconds (UTC).

Importing this module is cheap: numpy, astropy and sgp4 are imported inside
the functions that need them, because every service imports ``shared``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only; the real imports are lazy
    import numpy as np
    from astropy.coordinates import EarthLocation
    from astropy.time import Time

__all__ = [
    "BODIES",
    "CATALOGUE",
    "CatalogueSource",
    "TleSet",
    "UnknownSourceError",
    "body_to_azel",
    "check_tle",
    "configure_offline",
    "lookup_body",
    "lookup_source",
    "parse_tle_text",
    "radec_to_azel",
    "rise_time",
    "tle_epoch_unix",
    "tle_to_azel",
]

_configured = False


def configure_offline() -> None:
    """Make astropy work from its bundled data only.  Idempotent."""
    global _configured
    if _configured:
        return
    from astropy.utils import data, iers

    # Use the IERS tables shipped in astropy-iers-data instead of fetching.
    iers.conf.auto_download = False
    # Past the end of the bundled table, warn (and extrapolate) rather than
    # raise; arc-second-level UT1/polar-motion errors do not matter here.
    iers.conf.iers_degraded_accuracy = "warn"
    # Belt and braces: any other download attempt fails at once, not after a
    # network timeout.
    data.conf.allow_internet = False
    _configured = True


# --------------------------------------------------------------------------
# Catalogue


@dataclass(frozen=True)
class CatalogueSource:
    name: str
    ra_deg: float  # ICRS (J2000)
    dec_deg: float
    aliases: tuple[str, ...]
    description: str


class UnknownSourceError(ValueError):
    pass


def _ra(hms: str) -> float:
    h, m, s = (float(p) for p in hms.split())
    return 15.0 * (h + m / 60.0 + s / 3600.0)


def _dec(dms: str) -> float:
    # The sign is parsed from the string so that "-00 30 00" stays negative.
    sign = -1.0 if dms.strip().startswith("-") else 1.0
    d, m, s = (abs(float(p)) for p in dms.split())
    return sign * (d + m / 60.0 + s / 3600.0)


_SOURCES = [
    CatalogueSource("M33", _ra("01 33 50.02"), _dec("+30 39 36.7"),
                    ("Triangulum", "Triangulum Galaxy", "NGC 598"),
                    "Triangulum Galaxy; HI target"),
    CatalogueSource("Cas A", _ra("23 23 24.0"), _dec("+58 48 54"),
                    ("Cassiopeia A", "3C 461"),
                    "Supernova remnant; brightest radio source at low GHz"),
    CatalogueSource("Cyg A", _ra("19 59 28.36"), _dec("+40 44 02.1"),
                    ("Cygnus A", "3C 405"),
                    "Radio galaxy"),
    CatalogueSource("Tau A", _ra("05 34 31.94"), _dec("+22 00 52.2"),
                    ("Taurus A", "Crab", "Crab Nebula", "M1", "3C 144"),
                    "Crab Nebula, supernova remnant"),
    CatalogueSource("Vir A", _ra("12 30 49.42"), _dec("+12 23 28.0"),
                    ("Virgo A", "M87", "NGC 4486", "3C 274"),
                    "Radio galaxy M87"),
    CatalogueSource("Sgr A*", _ra("17 45 40.04"), _dec("-29 00 28.2"),
                    ("Sagittarius A*",),
                    "Galactic Centre"),
    CatalogueSource("Orion A", _ra("05 35 17.3"), _dec("-05 23 28"),
                    ("M42", "Orion Nebula", "NGC 1976"),
                    "Orion Nebula, HII region"),
]

CATALOGUE: dict[str, CatalogueSource] = {s.name: s for s in _SOURCES}


def _key(name: str) -> str:
    return "".join(name.split()).casefold()


_INDEX: dict[str, CatalogueSource] = {}
for _s in _SOURCES:
    for _n in (_s.name, *_s.aliases):
        assert _key(_n) not in _INDEX, f"duplicate catalogue name {_n!r}"
        _INDEX[_key(_n)] = _s


def lookup_source(name: str) -> CatalogueSource:
    """Find a source by name or alias, ignoring case and spaces ("m 33")."""
    try:
        return _INDEX[_key(name)]
    except KeyError:
        known = ", ".join(
            f"{s.name} ({', '.join(s.aliases)})" for s in CATALOGUE.values())
        raise UnknownSourceError(
            f"unknown source {name!r}; known: {known}") from None


# --------------------------------------------------------------------------
# Positions


def _times(unix_times) -> Time:
    import numpy as np
    from astropy.time import Time

    configure_offline()
    return Time(np.atleast_1d(np.asarray(unix_times, dtype=float)),
                format="unix", scale="utc")


def _location(lat_deg: float, lon_deg: float, height_m: float) -> EarthLocation:
    import astropy.units as u
    from astropy.coordinates import EarthLocation

    # Keywords on purpose: the positional order of from_geodetic is lon, lat.
    return EarthLocation.from_geodetic(lon=lon_deg * u.deg, lat=lat_deg * u.deg,
                                       height=height_m * u.m)


def _altaz(t: Time, loc: EarthLocation):
    import astropy.units as u
    from astropy.coordinates import AltAz

    return AltAz(obstime=t, location=loc, pressure=0 * u.hPa)  # no refraction


def radec_to_azel(ra_deg: float, dec_deg: float, unix_times,
                  lat_deg: float, lon_deg: float, height_m: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """ICRS RA/Dec (deg) to topocentric Az/El (deg) at each unix time.

    One vectorised transform for all times (a per-time loop is ~50x slower).
    """
    import astropy.units as u
    from astropy.coordinates import SkyCoord

    t = _times(unix_times)
    aa = SkyCoord(ra=ra_deg * u.deg, dec=dec_deg * u.deg, frame="icrs").transform_to(
        _altaz(t, _location(lat_deg, lon_deg, height_m)))
    return aa.az.deg, aa.alt.deg


def _tle_checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (c == "-") for c in line[:68]) % 10


def check_tle(line1: str, line2: str) -> tuple[str, str]:
    """The two lines without trailing blanks, if they are a well-formed element set; else ValueError
    naming the problem (length and line number, checksum, lines of two satellites)."""
    line1, line2 = line1.rstrip(), line2.rstrip()
    for i, line in ((1, line1), (2, line2)):
        if len(line) != 69 or not line.startswith(f"{i} "):
            raise ValueError(f"malformed TLE line {i} (want 69 characters "
                             f"starting '{i} '): {line[:80]!r}")
        if not line[68].isdigit() or int(line[68]) != _tle_checksum(line):
            raise ValueError(f"TLE line {i} checksum mismatch: last digit "
                             f"{line[68]!r}, computed {_tle_checksum(line)}")
    if line1[2:7] != line2[2:7]:
        raise ValueError(f"TLE lines are for different satellites: "
                         f"{line1[2:7]!r} vs {line2[2:7]!r}")
    tle_epoch_unix(line1)
    return line1, line2


def tle_epoch_unix(line1: str) -> float:
    """The element set's epoch (line 1, columns 19-32: two-digit year, day of year with fraction)."""
    import datetime as dt

    try:
        yy, day = int(line1[18:20]), float(line1[20:32])
    except ValueError:
        raise ValueError(f"TLE line 1: epoch {line1[18:32]!r} is not YYDDD.DDDDDDDD") from None
    if not 1.0 <= day < 367.0:
        raise ValueError(f"TLE line 1: epoch day {day} is not a day of the year")
    year = 2000 + yy if yy < 57 else 1900 + yy  # the format's own rule: 57-99 are 1957-1999
    start = dt.datetime(year, 1, 1, tzinfo=dt.timezone.utc).timestamp()
    return start + (day - 1.0) * 86400.0


def tle_revs_per_day(line2: str) -> float:
    """The mean motion of an element set (line 2, columns 53-63), revolutions a day."""
    try:
        return float(line2[52:63])
    except ValueError:
        raise ValueError(f"TLE line 2: mean motion {line2[52:63]!r} is not a number") from None


@dataclass(frozen=True)
class TleSet:
    name: str    # the name line ("" in the 2-line format)
    line1: str
    line2: str
    line_no: int  # where the set starts in its file (1-based)

    @property
    def norad_id(self) -> str:
        return self.line1[2:7].strip()


def parse_tle_text(text: str, source: str = "TLE text") -> list[TleSet]:
    """Every element set in a TLE file: the 3-line format (a name line, then lines 1 and 2; a leading
    "0 " on the name, as Space-Track writes it, is dropped) or the 2-line one, mixed or not.  Blank
    lines and lines starting with '#' are skipped.  Anything else, or a set that fails
    :func:`check_tle`, is a ValueError naming `source` and the line number."""
    lines = [(i + 1, ln.rstrip()) for i, ln in enumerate(text.splitlines())]
    lines = [(i, ln) for i, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    sets, k = [], 0
    while k < len(lines):
        no, ln = lines[k]
        name = ""
        if not ln.startswith("1 "):
            if ln.startswith("2 "):
                raise ValueError(f"{source}:{no}: TLE line 2 without its line 1")
            name = ln[2:].strip() if ln.startswith("0 ") else ln.strip()
            k += 1
            if k >= len(lines):
                raise ValueError(f"{source}:{no}: {name[:40]!r} is not followed by TLE lines 1 and 2")
        if k + 1 >= len(lines) or not lines[k][1].startswith("1 ") or not lines[k + 1][1].startswith("2 "):
            at, what = lines[min(k, len(lines) - 1)]
            raise ValueError(f"{source}:{at}: expected TLE lines 1 and 2"
                             + (f" after the name {name[:40]!r}" if name else "") + f", got {what[:40]!r}")
        try:
            l1, l2 = check_tle(lines[k][1], lines[k + 1][1])
        except ValueError as exc:
            raise ValueError(f"{source}:{lines[k][0]}: {exc}") from None
        sets.append(TleSet(name, l1, l2, no))
        k += 2
    if not sets:
        raise ValueError(f"{source}: no element sets in it")
    return sets


def tle_to_azel(line1: str, line2: str, unix_times,
                lat_deg: float, lon_deg: float, height_m: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Topocentric Az/El (deg) of a satellite from its two-line element set."""
    import astropy.units as u
    import numpy as np
    from astropy.coordinates import ITRS, TEME, CartesianRepresentation
    from sgp4.api import SGP4_ERRORS, Satrec

    line1, line2 = check_tle(line1, line2)
    try:
        sat = Satrec.twoline2rv(line1, line2)
    except Exception as exc:  # sgp4 raises ValueError/IndexError on bad fields
        raise ValueError(f"cannot parse TLE: {exc}") from exc

    t = _times(unix_times)
    # sgp4 takes UTC Julian dates split in two for precision.
    err, r, _v = sat.sgp4_array(np.ravel(t.jd1), np.ravel(t.jd2))
    if np.any(err):
        code = int(err[np.nonzero(err)[0][0]])
        raise ValueError(f"sgp4 error {code}: {SGP4_ERRORS.get(code, 'unknown')}")

    teme = TEME(CartesianRepresentation(r.T.reshape((3, *t.shape)) * u.km),
                obstime=t)
    # The satellite seen from the site, in the Earth-fixed frame: topocentric ITRS goes to AltAz
    # by a rotation alone.  A geocentric ITRS position would go through CIRS, with the stellar
    # aberration and light deflection of a distant source: 0.084 deg off for an ISS-class pass
    # near culmination, 0.0007 deg for a GEO satellite (tests/test_passes.py checks it against a
    # computation written out there).
    loc = _location(lat_deg, lon_deg, height_m)
    topo = teme.transform_to(ITRS(obstime=t)).cartesian.without_differentials() - loc.get_itrs(t).cartesian
    aa = ITRS(topo, obstime=t, location=loc).transform_to(_altaz(t, loc))
    return aa.az.deg, aa.alt.deg


# --------------------------------------------------------------------------
# The Sun, the Moon and the planets

BODIES = ("sun", "moon", "mercury", "venus", "mars", "jupiter", "saturn", "uranus", "neptune")


def lookup_body(name: str) -> str:
    """A solar-system body's name as astropy knows it (case and spaces ignored), else ValueError."""
    key = _key(str(name))
    if key not in BODIES:
        raise UnknownSourceError(f"unknown body {name!r}; known: {', '.join(BODIES)}")
    return key


def body_to_azel(name: str, unix_times, lat_deg: float, lon_deg: float, height_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Topocentric Az/El (deg) of the Sun, the Moon or a planet, from astropy's built-in ephemeris
    (ERFA's analytic series: no kernel to download).  The position is computed for the site itself,
    so the Moon's parallax (up to ~1 deg) is in it."""
    from astropy.coordinates import get_body

    t = _times(unix_times)
    loc = _location(lat_deg, lon_deg, height_m)
    # ephemeris= rather than the solar_system_ephemeris setting: that is global state, and a
    # service answers queries on several threads.
    aa = get_body(lookup_body(name), t, location=loc, ephemeris="builtin").transform_to(_altaz(t, loc))
    return aa.az.deg, aa.alt.deg


def rise_time(ra_deg: float, dec_deg: float, t_start: float, t_end: float,
              el_limit_deg: float, lat_deg: float, lon_deg: float,
              height_m: float, step_s: float = 60.0) -> float | None:
    """First unix time in [t_start, t_end] with El >= el_limit_deg.

    Returns t_start if the source is already up, None if it stays below the
    limit at every grid point (a pass shorter than step_s can be missed).
    The crossing is refined to about 1 s by bisection.
    """
    import numpy as np

    if t_end < t_start:
        raise ValueError(f"t_end {t_end} is before t_start {t_start}")
    if step_s <= 0:
        raise ValueError(f"step_s must be positive, got {step_s}")
    grid = np.append(np.arange(t_start, t_end, step_s), t_end)

    def el(t):
        return radec_to_azel(ra_deg, dec_deg, t, lat_deg, lon_deg, height_m)[1]

    up = np.nonzero(el(grid) >= el_limit_deg)[0]
    if up.size == 0:
        return None
    i = int(up[0])
    if i == 0:
        return float(t_start)
    lo, hi = float(grid[i - 1]), float(grid[i])  # el(lo) < limit <= el(hi)
    while hi - lo > 1.0:
        mid = 0.5 * (lo + hi)
        if el(mid)[0] >= el_limit_deg:
            hi = mid
        else:
            lo = mid
    return hi
