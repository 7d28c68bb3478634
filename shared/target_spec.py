"""Target specs, the maps that say what to track (shared/physics/targets.py has their catalogue and
what each kind means): one msgspec Struct a kind, tagged by the map's `kind`, with its keys' limits.

A spec travels as a plain map (in messages, in scenario files); `parse_target` checks one and
gives its typed form, or a TargetSpecError naming the kind, the key and the limit.
"""

from __future__ import annotations

from typing import Any, Union

import msgspec

from shared.fields import Finite, Str, error_text, integer, real, text

DEFAULT_TLE_MAX_AGE_DAYS = 14.0  # older elements than this at the time of use give a warning
MAX_WALK_S = 3 * 86400.0  # a random walk is integrated on a 1 s grid (~3 us a step): at most three days of it
TLE_LINE_LEN = 80  # a TLE line is 69 characters; room for trailing spaces


class TargetSpecError(ValueError):
    """A target spec that cannot be used."""


class Spec(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, frozen=True, tag_field="kind"):
    """What every kind has: a name to show (the kind's own where none is given)."""

    name: Str = ""

    @property
    def kind(self) -> str:
        return type(self).__struct_config__.tag

    @property
    def label(self) -> str:
        return self.name or self.kind


class Catalog(Spec, tag="catalog"):
    """A source of shared/physics/astro.py's catalogue, by name."""


class RaDec(Spec, tag="radec"):
    ra_deg: real(0, 360)
    dec_deg: real(-90, 90)


class Fixed(Spec, tag="fixed"):
    """A fixed direction: Az/El, or X/Y."""

    az_deg: real(-360, 360) | None = None
    el_deg: real(-90, 90) | None = None
    x_deg: real(-90, 90) | None = None
    y_deg: real(-90, 90) | None = None

    def __post_init__(self) -> None:
        pair = ("az_deg", "el_deg") if (self.az_deg, self.el_deg) != (None, None) else ("x_deg", "y_deg")
        missing = [key for key in pair if getattr(self, key) is None]
        if missing:
            raise ValueError(f"missing {' and '.join(map(repr, missing))} (give az_deg and el_deg, or x_deg and y_deg)")


class Tle(Spec, tag="tle"):
    line1: text(TLE_LINE_LEN) | None = None
    line2: text(TLE_LINE_LEN) | None = None
    max_age_days: real(0.0, 36500.0) = DEFAULT_TLE_MAX_AGE_DAYS
    file: text(4096) | None = None  # read where the scenario or target list is loaded (shared/scenario.py)


class Body(Spec, tag="body"):
    """The Sun, the Moon or a planet, by name."""


class RandomWalk(Spec, tag="random_walk"):
    """A seeded random walk in X/Y (shared/physics/random_walk.py): anyone holding the spec computes the same path."""

    x0_deg: real(-89, 89)
    y0_deg: real(-89, 89)
    sigma_v_deg_s: real(0, 10)
    tau_s: real(1e-3, 1e9)
    t0: Finite
    duration_s: real(1, MAX_WALK_S)
    max_speed_deg_s: real(0, 10) = 0.05
    bound_deg: real(1, 89) = 60.0
    seed: integer(0, 2**32 - 1) = 0


TargetSpec = Union[Catalog, RaDec, Fixed, Tle, Body, RandomWalk]
KINDS: dict[str, type[Spec]] = {cls.__struct_config__.tag: cls for cls in TargetSpec.__args__}
TARGET_KINDS = tuple(KINDS)


def parse_target(spec: Any) -> TargetSpec:
    """A spec map checked and typed; TargetSpecError names the kind, the key and the limit."""
    if not isinstance(spec, dict):
        raise TargetSpecError(f"target spec must be a map, got {type(spec).__name__}")
    kind = spec.get("kind")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise TargetSpecError(f"unknown target kind {str(kind)[:40]!r}; known: {', '.join(TARGET_KINDS)}")
    extra = sorted(str(k)[:40] for k in spec if k != "kind" and k not in cls.__struct_fields__)
    if extra:
        raise TargetSpecError(f"target {kind!r}: unknown key(s) {', '.join(extra[:8])}")
    try:
        return msgspec.convert(spec, cls)
    except msgspec.ValidationError as exc:
        raise TargetSpecError(error_text(exc, cls, f"target {kind!r}", data=spec).replace(": field ", ": ", 1)) from None
