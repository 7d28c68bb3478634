"""A two-axis mount's pointing model: where the beam really points, as a sum of named terms.

The model says how far the beam's direction is off the direction the axis angles say, written as
offsets of the axis angles themselves: the beam points where a perfect mount at

    (axis1 + d1, axis2 + d2),   (d1, d2) = sum_k c_k * f_k(axis1, axis2)

would point.  Each term k is a physical imperfection with a coefficient c_k (degrees) and a
shape f_k; the model is linear in the coefficients (as TPOINT's are), so a least-squares fit of
measured offsets finds them (shared/physics/pointing_fit.py).  It is a first-order model: exact to the
square of the coefficients in radians (for 0.5 deg terms, about 0.002 deg), which is how small the
imperfections of a working mount are.

Both geometries (shared/physics/mount_geometry.py) are the same kind of mount: a *first* axis fixed to
the ground, turning the whole upper mount by an angle p, and a *second* axis it carries, turning
the beam by an angle s away from the first axis' equator towards its pole.  In a frame (A, B, P)
with P along the first axis,

    beam = cos s (cos p A + sin p B) + sin s P.

- ``xy``, the paper's X-over-Y mount: the first axis is horizontal east-west (P = east), p = Y
  (primary, north-south motion) and s = X (secondary, east-west); A = up, B = north.  The axes'
  poles are the east and west horizon.  Axis 1 is X, axis 2 is Y.
- ``azel``: the first axis is vertical (P = up), p = azimuth, s = elevation; A = north,
  B = east.  The pole is the zenith.  Axis 1 is Az, axis 2 is El.

The terms, with (dp, ds) the offsets of the first and second axis per unit coefficient (the
names are TPOINT's for Az/El, and the same letters for the X-over-Y mount):

=========  =========  ===============================  ==========================================
 xy        azel       (dp, ds)                         physical meaning
=========  =========  ===============================  ==========================================
 IX        IE         (0, 1)                           index offset of the second axis: its
                                                       encoder's zero is off by c
 IY        IA         (1, 0)                           index offset of the first axis
 C         CA         (sec s, 0)                       collimation: the beam is not perpendicular
                                                       to the second axis; it leans by c along
                                                       that axis, which is c / cos s of the first
                                                       axis' angle
 NP        NPAE       (tan s, 0)                       the two axes are not perpendicular: the
                                                       second axis is turned by c about the beam
 TN        AN         xy: (cos p tan s, -sin p)        the first axis tilted by c towards north:
                      azel: -(sin p tan s, cos p)      xy, the Y axis' east end turned north (its
                                                       azimuth is off); azel, the azimuth axis'
                                                       top leans north
 TU        AE         xy: -(sin p tan s, cos p)        the first axis tilted by c the other way:
                      azel: (cos p tan s, -sin p)      xy, the Y axis' east end raised (it is not
                                                       level); azel, the azimuth axis' top leans
                                                       east
 TF        TF         xy: (sin p / cos s, sin s cos p) gravity droop: the dish and its feed sag
                      azel: (0, -cos s)                under their weight, so the beam drops
                                                       towards the horizon by c cos(El): most at
                                                       the horizon, none at the zenith
=========  =========  ===============================  ==========================================

Why these shapes.  A tilt of the first axis is a small rotation w of the whole mount, which
moves the beam d by w x d; projected on the sky's axis directions (d beam / ds, and d beam / dp
whose length is cos s) that is the pair above, for w along A (first row: sin s cos p / cos s on
p, -sin p on s) and along B.  A rotation about P itself is an index offset of the first axis,
so only two tilts are independent.  Droop moves the beam by -c (up - (up . d) d), and the same
projection gives its row.  Collimation and non-perpendicularity move the beam across the second
axis' plane, so only the first axis' angle takes them up, by 1 / cos s (a constant lean) and by
tan s (a lean that grows from nothing on the first axis' equator).  The index offsets,
pointing_model_x_deg / _y_deg in [sim], are offsets of axis 1 and axis 2 as they always were.

Every term but the index offsets grows as 1 / cos s towards the first axis' pole, where no mount
tracks (an Az/El mount's zenith keyhole; the X-over-Y mount's east and west horizon); the shapes
are evaluated no closer than POLE_GUARD_DEG to it, so that a parked Az/El dish (El 90) gives
finite numbers.

Pure numpy, no I/O.  Everything takes scalars or arrays of axis angles (degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from shared.physics import coords
from shared.physics.coords import _scalar

POLE_GUARD_DEG = 1.0  # the shapes' 1 / cos s is taken no nearer than this to the first axis' pole

GEOMETRIES = ("xy", "azel")

# The terms of each geometry in one order (the coefficient vector's), index offsets of axis 1 and 2 first.
TERMS: dict[str, tuple[str, ...]] = {
    "xy": ("IX", "IY", "C", "NP", "TN", "TU", "TF"),
    "azel": ("IA", "IE", "CA", "NPAE", "AN", "AE", "TF"),
}

DESCRIPTIONS: dict[str, str] = {
    "IX": "index offset of the X axis", "IY": "index offset of the Y axis",
    "C": "collimation (beam not perpendicular to the X axis)", "NP": "non-perpendicularity of the X and Y axes",
    "TN": "Y axis' east end turned north", "TU": "Y axis' east end raised", "TF": "gravity droop (c cos El)",
    "IA": "index offset of the azimuth axis", "IE": "index offset of the elevation axis",
    "CA": "collimation (beam not perpendicular to the elevation axis)",
    "NPAE": "non-perpendicularity of the azimuth and elevation axes",
    "AN": "azimuth axis tilted north", "AE": "azimuth axis tilted east",
}


class PointingModelError(ValueError):
    """A model that cannot be built as asked (an unknown geometry or term); says which."""


def terms_of(geometry: str) -> tuple[str, ...]:
    if geometry not in TERMS:
        raise PointingModelError(f"unknown mount geometry {geometry!r}; known: {', '.join(GEOMETRIES)}")
    return TERMS[geometry]


def check_terms(geometry: str, terms: Sequence[str] | None) -> tuple[str, ...]:
    """The terms asked for (all of the geometry's when None), in the geometry's order; an unknown one
    is an error that lists the known."""
    known = terms_of(geometry)
    if terms is None:
        return known
    unknown = [t for t in terms if t not in known]
    if unknown:
        raise PointingModelError(f"unknown term(s) {', '.join(map(str, unknown))} for a {geometry} mount; "
                                 f"known: {', '.join(known)}")
    if not terms:
        raise PointingModelError("no terms to fit: name at least one of " + ", ".join(known))
    return tuple(t for t in known if t in terms)


def first_and_second(geometry: str, axis1, axis2) -> tuple[np.ndarray, np.ndarray]:
    """The first axis' angle p and the second's s (radians), s kept off the pole."""
    a1 = np.radians(np.asarray(axis1, dtype=float))
    a2 = np.radians(np.asarray(axis2, dtype=float))
    p, s = (a2, a1) if geometry == "xy" else (a1, a2)
    guard = math.radians(90.0 - POLE_GUARD_DEG)
    return p, np.clip(s, -guard, guard)


def _shapes(geometry: str, p, s, xp) -> dict[str, tuple]:
    """Each term's (dp, ds) at first- and second-axis angles p, s (radians; s already off the pole),
    with xp's sin, cos and tan: numpy's for arrays, math's for one position (the simulator's, a few
    times a dwell, where numpy's overhead would be most of the cost).  The one copy of the formulas."""
    sin_p, cos_p, sin_s, cos_s = xp.sin(p), xp.cos(p), xp.sin(s), xp.cos(s)
    sec, tan = 1.0 / cos_s, xp.tan(s)
    # (dp, ds) of a small rotation of the whole mount about its frame's A and B directions.
    about_a = (cos_p * tan, -sin_p)
    about_b = (sin_p * tan, cos_p)
    if geometry == "xy":
        return {"IX": (0.0, 1.0), "IY": (1.0, 0.0), "C": (sec, 0.0), "NP": (tan, 0.0),
                "TN": about_a, "TU": (-about_b[0], -about_b[1]), "TF": (sin_p * sec, sin_s * cos_p)}
    return {"IA": (1.0, 0.0), "IE": (0.0, 1.0), "CA": (sec, 0.0), "NPAE": (tan, 0.0),
            "AN": (-about_b[0], -about_b[1]), "AE": about_a, "TF": (0.0, -cos_s)}


def _axis_offsets(geometry: str, shapes: dict[str, tuple], weights: Mapping[str, object]) -> tuple:
    """(d1, d2): the terms' (dp, ds) shapes weighted by their coefficients (floats, or one per mount)
    and summed, in the geometry's axis order (axis 1 is the second axis on an X/Y mount)."""
    dp = sum(c * shapes[name][0] for name, c in weights.items())
    ds = sum(c * shapes[name][1] for name, c in weights.items())
    return (ds, dp) if geometry == "xy" else (dp, ds)


def design_matrix(geometry: str, axis1, axis2, terms: Sequence[str] | None = None) -> np.ndarray:
    """The partials of the offsets (d1, d2) with respect to each term's coefficient, shape
    (..., 2, len(terms)): row 0 is axis 1's offset, row 1 axis 2's.  The model is linear, so this
    is also each term's shape, and offsets = design_matrix @ coefficients."""
    names = check_terms(geometry, terms)
    p, s = np.broadcast_arrays(*first_and_second(geometry, axis1, axis2))
    shapes = _shapes(geometry, p, s, np)
    cols = []
    for name in names:
        dp, ds = (np.broadcast_to(np.asarray(v, dtype=float), p.shape) for v in shapes[name])
        d1, d2 = (ds, dp) if geometry == "xy" else (dp, ds)
        cols.append(np.stack([d1, d2], axis=-1))
    return np.stack(cols, axis=-1)


def offsets_per_mount(geometry: str, axis1: np.ndarray, axis2: np.ndarray,
                      coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d1, d2), degrees, for n mounts at once, each with its own model: axis angles (n,) and
    coefficients (n, terms) in terms_of(geometry)'s order (the training env's dishes, a few times a
    step, where building design_matrix would be most of the cost)."""
    names = terms_of(geometry)
    c = np.asarray(coefficients, dtype=float)
    if c.ndim != 2 or c.shape[1] != len(names):
        raise PointingModelError(f"coefficients of shape (n, {len(names)}) needed ({', '.join(names)}), got {c.shape}")
    p, s = first_and_second(geometry, axis1, axis2)
    return _axis_offsets(geometry, _shapes(geometry, p, s, np), {name: c[:, i] for i, name in enumerate(names)})


def offsets(geometry: str, axis1, axis2, coefficients: Mapping[str, float] | Sequence[float],
            terms: Sequence[str] | None = None) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(d1, d2), degrees: how far the beam is off the axes' direction, as offsets of the axis angles.
    `coefficients` is a map by term name (missing terms are zero) or a vector in `terms`' order."""
    names = check_terms(geometry, terms)
    if isinstance(coefficients, Mapping):
        check_terms(geometry, list(coefficients) or None)
        c = np.array([float(coefficients.get(n, 0.0)) for n in names])
    else:
        c = np.asarray(coefficients, dtype=float)
        if c.shape != (len(names),):
            raise PointingModelError(f"{len(names)} coefficients needed ({', '.join(names)}), got {c.shape}")
    d = design_matrix(geometry, axis1, axis2, names) @ c
    return _scalar(d[..., 0]), _scalar(d[..., 1])


def sky_to_axes(geometry: str, x_deg, y_deg):
    """The axis angles of a sky direction (X/Y), without the mount's limits: X/Y itself, or Az/El."""
    terms_of(geometry)
    return (x_deg, y_deg) if geometry == "xy" else coords.xy_to_azel(x_deg, y_deg)


def axes_to_sky(geometry: str, axis1, axis2):
    terms_of(geometry)
    return (axis1, axis2) if geometry == "xy" else coords.azel_to_xy(axis1, axis2)


def axis_difference(geometry: str, a1, a2, b1, b2):
    """(a - b) per axis, an azimuth's taken the short way round (a turn is no offset)."""
    d1 = np.asarray(a1, dtype=float) - np.asarray(b1, dtype=float)
    if geometry == "azel":
        d1 = (d1 + 180.0) % 360.0 - 180.0
    return _scalar(d1), _scalar(np.asarray(a2, dtype=float) - np.asarray(b2, dtype=float))


@dataclass(frozen=True)
class PointingModel:
    """A geometry's terms with their coefficients (degrees; terms left out are zero)."""

    geometry: str
    coefficients: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        unknown = [k for k in self.coefficients if k not in terms_of(self.geometry)]
        if unknown:
            raise PointingModelError(f"unknown term(s) {', '.join(unknown)} for a {self.geometry} mount; "
                                     f"known: {', '.join(terms_of(self.geometry))}")
        bad = [k for k, v in self.coefficients.items() if not math.isfinite(float(v))]
        if bad:
            raise PointingModelError(f"term(s) {', '.join(bad)} have no finite coefficient")

    @classmethod
    def from_sim(cls, sim, geometry: str) -> "PointingModel":
        """The simulator's model: [sim] pointing_model_x_deg / _y_deg (the index offsets of axis 1
        and 2) and [sim.pointing] (shared.config.SimConfig)."""
        values = (sim.pointing_model_x_deg, sim.pointing_model_y_deg, sim.pointing.collimation_deg,
                  sim.pointing.nonperpendicularity_deg, sim.pointing.tilt_north_deg, sim.pointing.tilt_cross_deg,
                  sim.pointing.droop_deg)
        return cls(geometry, dict(zip(terms_of(geometry), (float(v) for v in values))))

    @property
    def is_zero(self) -> bool:
        return not any(self.coefficients.values())

    def offsets(self, axis1, axis2):
        """(d1, d2), degrees, at axis angles (arrays too)."""
        if np.ndim(axis1) == 0 and np.ndim(axis2) == 0:
            return self._offsets_at(float(axis1), float(axis2))
        if self.is_zero:
            z = np.zeros(np.broadcast(np.asarray(axis1), np.asarray(axis2)).shape)
            return _scalar(z), _scalar(z.copy())
        return offsets(self.geometry, axis1, axis2, self.coefficients)

    def _offsets_at(self, axis1: float, axis2: float) -> tuple[float, float]:
        """offsets() at one position, in plain floats."""
        if self.is_zero:
            return 0.0, 0.0
        guard = math.radians(90.0 - POLE_GUARD_DEG)
        a1, a2 = math.radians(axis1), math.radians(axis2)
        p, s = (a2, a1) if self.geometry == "xy" else (a1, a2)
        shapes = _shapes(self.geometry, p, min(max(s, -guard), guard), math)
        d1, d2 = _axis_offsets(self.geometry, shapes, self.coefficients)
        return float(d1), float(d2)

    def beam_axes(self, axis1, axis2):
        """The axis angles a perfect mount would need to point where this one's beam points."""
        d1, d2 = self.offsets(axis1, axis2)
        return axis1 + d1, axis2 + d2

    def command_for(self, x_deg: float, y_deg: float, iterations: int = 4) -> tuple[float, float]:
        """The sky direction (X/Y, the encoder frame) to command so that the beam points at (x, y):
        the axes A with A + d(A) = axes(x, y), by fixed-point iteration (d changes by a small
        fraction of itself over d, so each pass gains that factor)."""
        t1, t2 = sky_to_axes(self.geometry, x_deg, y_deg)
        a1, a2 = float(t1), float(t2)
        for _ in range(iterations):
            d1, d2 = self.offsets(a1, a2)
            a1, a2 = float(t1) - float(d1), float(t2) - float(d2)
        x, y = axes_to_sky(self.geometry, a1, a2)
        return float(x), float(y)
