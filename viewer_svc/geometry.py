"""Pure geometry of the 3D scene: the mount's two rotations, the dish and beam meshes,
sky positions and the colour scale.  No viser here, so all of it is unit-tested.

Scene frame: east-north-up (x = E, y = N, z = up), one unit is one metre of a
model dish 2 m across.  The sky sphere is centred on the intersection of the
mount's axes, so a direction drawn from the dish reaches the sky point it names.
"""

from __future__ import annotations

import math

import numpy as np

from shared.physics import coords

SKY_RADIUS = 10.0
AXIS_HEIGHT = 1.6
DISH_RADIUS = 1.0
DISH_FOCAL = 0.55


def quat_about(axis: str, angle_deg: float) -> tuple[float, float, float, float]:
    """wxyz of a rotation by angle about the x, y or z axis."""
    h = math.radians(angle_deg) / 2.0
    c, s = math.cos(h), math.sin(h)
    v = {"x": (s, 0.0, 0.0), "y": (0.0, s, 0.0), "z": (0.0, 0.0, s)}[axis]
    return (c, *v)


def mount_rotations(x_deg: float, y_deg: float) -> tuple[tuple, tuple]:
    """(wxyz of the Y frame, wxyz of the X frame nested in it) for mount position X/Y.

    The lower (Y) axis lies east-west, fixed to the pedestal: turning it by Y tips
    the zenith towards the north, a rotation of -Y about east.  The upper (X) axis
    rides on it, along the Y frame's north; turning it by X tips the beam east, a
    rotation of +X about that axis.  Their product sends the dish's +z to
    (sin X, cos X sin Y, cos X cos Y), shared.physics.coords' direction of X/Y.
    """
    return quat_about("x", -y_deg), quat_about("y", x_deg)


def sky_points(x_deg, y_deg, radius: float = SKY_RADIUS) -> np.ndarray:
    """Points on the sky sphere (relative to the axes' intersection), shape (N, 3)."""
    return (coords.xy_to_enu(np.atleast_1d(x_deg), np.atleast_1d(y_deg)) * radius).astype(np.float32)


def paraboloid(radius: float = DISH_RADIUS, focal: float = DISH_FOCAL, rings: int = 8,
               sectors: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A dish z = r^2 / 4f opening along +z: (vertices, triangle faces)."""
    verts = [(0.0, 0.0, 0.0)]
    for i in range(1, rings + 1):
        r = radius * i / rings
        for j in range(sectors):
            a = 2.0 * math.pi * j / sectors
            verts.append((r * math.cos(a), r * math.sin(a), r * r / (4.0 * focal)))
    faces = []
    for j in range(sectors):
        faces.append((0, 1 + j, 1 + (j + 1) % sectors))
    for i in range(rings - 1):
        a0, b0 = 1 + i * sectors, 1 + (i + 1) * sectors
        for j in range(sectors):
            j1 = (j + 1) % sectors
            faces.append((a0 + j, b0 + j, b0 + j1))
            faces.append((a0 + j, b0 + j1, a0 + j1))
    return np.array(verts, np.float32), np.array(faces, np.uint32)


def cone(length: float, half_angle_deg: float, sectors: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """An open cone from the origin along +z (the beam out to its half-power width)."""
    r = length * math.tan(math.radians(half_angle_deg))
    verts = [(0.0, 0.0, 0.0)] + [(r * math.cos(2 * math.pi * j / sectors), r * math.sin(2 * math.pi * j / sectors),
                                  length) for j in range(sectors)]
    faces = [(0, 1 + j, 1 + (j + 1) % sectors) for j in range(sectors)]
    return np.array(verts, np.float32), np.array(faces, np.uint32)


def cylinder(radius: float, length: float, axis: str, sectors: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder centred on the origin along the x, y or z axis."""
    ring = [(radius * math.cos(2 * math.pi * j / sectors), radius * math.sin(2 * math.pi * j / sectors))
            for j in range(sectors)]
    verts = [(a, b, -length / 2) for a, b in ring] + [(a, b, length / 2) for a, b in ring]
    verts += [(0.0, 0.0, -length / 2), (0.0, 0.0, length / 2)]
    n = sectors
    faces = []
    for j in range(n):
        j1 = (j + 1) % n
        faces += [(j, j1, n + j1), (j, n + j1, n + j), (2 * n, j1, j), (2 * n + 1, n + j, n + j1)]
    v = np.array(verts, np.float32)
    order = {"x": [2, 0, 1], "y": [1, 2, 0], "z": [0, 1, 2]}[axis]
    return np.ascontiguousarray(v[:, order]), np.array(faces, np.uint32)


def circle_segments(points: np.ndarray) -> np.ndarray:
    """A closed polyline (N, 3) as line segments (N, 2, 3)."""
    p = np.asarray(points, np.float32)
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def elevation_circle(el_deg: float, radius: float = SKY_RADIUS, n: int = 72) -> np.ndarray:
    az = np.linspace(0.0, 360.0, n, endpoint=False)
    return circle_segments(coords.azel_to_enu(az, np.full_like(az, el_deg)) * radius)


class ColourScale:
    """SNR (dB) to RGB with a fixed colour map over a range that grows to the data in 5 dB steps."""

    def __init__(self, lo_db: float = 0.0, hi_db: float = 30.0, cmap: str = "viridis"):
        from matplotlib import colormaps

        self._lut = (colormaps[cmap](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)
        self.lo, self.hi = lo_db, hi_db

    def fit(self, values: np.ndarray) -> bool:
        """Widen the range to cover `values`; True if it changed."""
        v = np.asarray(values, float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return False
        lo = min(self.lo, 5.0 * math.floor(float(v.min()) / 5.0))
        hi = max(self.hi, 5.0 * math.ceil(float(v.max()) / 5.0))
        changed = (lo, hi) != (self.lo, self.hi)
        self.lo, self.hi = lo, hi
        return changed

    def colours(self, values) -> np.ndarray:
        v = np.asarray(values, float)
        frac = np.clip((np.nan_to_num(v, nan=self.lo) - self.lo) / max(self.hi - self.lo, 1e-9), 0.0, 1.0)
        return self._lut[(frac * 255).astype(int)]

    def bar(self, width: int = 256, height: int = 14) -> np.ndarray:
        """The colour bar as an image, low on the left."""
        row = self._lut[np.linspace(0, 255, width).astype(int)]
        return np.repeat(row[None, :, :], height, axis=0)
