"""The SNR map as the paper draws it: an interpolated image of the SNR over the X-Y offsets of
the dwells from the target, with labelled axes, units and a colour bar.

`grid` interpolates (inverse-distance weighting of the nearest dwells, numpy only) on a square of
offsets around the target; `render` draws it with matplotlib into an RGB array the page shows.
"""

from __future__ import annotations

import numpy as np

GRID = 41          # cells per side
NEAREST = 8        # dwells each cell's value is weighted from
POWER = 2.0        # inverse-distance weighting's power
MOST_DWELLS = 1000  # the latest dwells only: older ones belong to other parts of the sky


def grid(dx, dy, snr_db, half_deg: float, n: int = GRID) -> np.ndarray | None:
    """(n, n) SNR in dB over offsets [-half, half]^2 (rows: Y from -half up, columns: X), or None
    with fewer than 3 finite dwells.  Cells farther than an eighth of the square's side from any
    dwell are NaN: the map shows where it was measured, not what the weighting makes up."""
    dx, dy, snr = (np.asarray(a, float)[-MOST_DWELLS:] for a in (dx, dy, snr_db))
    ok = np.isfinite(dx) & np.isfinite(dy) & np.isfinite(snr)
    dx, dy, snr = dx[ok], dy[ok], snr[ok]
    if dx.size < 3:
        return None
    axis = np.linspace(-half_deg, half_deg, n)
    gx, gy = np.meshgrid(axis, axis)
    d = np.hypot(gx.reshape(-1, 1) - dx[None, :], gy.reshape(-1, 1) - dy[None, :])  # (cells, dwells)
    k = min(NEAREST, dx.size)
    idx = np.argpartition(d, k - 1, axis=1)[:, :k]
    dk = np.take_along_axis(d, idx, axis=1)
    w = 1.0 / np.maximum(dk, 1e-6) ** POWER
    values = (w * snr[idx]).sum(axis=1) / w.sum(axis=1)
    values[dk.min(axis=1) > half_deg / 4] = np.nan
    return values.reshape(n, n)


def render(values: np.ndarray | None, half_deg: float, lo_db: float, hi_db: float, beamwidth_deg: float,
           n_dwells: int, width_px: int = 420, height_px: int = 340) -> np.ndarray:
    """The map as an RGB image (height, width, 3), uint8: axes in degrees, the colour bar in dB,
    the beam's half-power circle around the target.  With no map yet, the axes and a note."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)  # its own canvas: no pyplot, no global backend, safe off the main thread
    ax = fig.add_subplot(1, 1, 1)
    extent = (-half_deg, half_deg, -half_deg, half_deg)
    if values is not None:
        im = ax.imshow(values, origin="lower", extent=extent, vmin=lo_db, vmax=hi_db, cmap="viridis",
                       interpolation="bilinear")
        fig.colorbar(im, ax=ax, label="SNR (dB)", fraction=0.046, pad=0.04)
    else:
        ax.text(0, 0, "no dwells yet", ha="center", va="center", fontsize=9, color="0.4")
    t = np.linspace(0, 2 * np.pi, 121)
    r = beamwidth_deg / 2
    ax.plot(r * np.cos(t), r * np.sin(t), color="white", lw=0.8, ls="--")
    ax.plot([0], [0], "+", color="red", ms=8)
    ax.set_xlim(-half_deg, half_deg)
    ax.set_ylim(-half_deg, half_deg)
    ax.set_aspect("equal")
    ax.set_xlabel("X offset from the target (deg)", fontsize=8)
    ax.set_ylabel("Y offset from the target (deg)", fontsize=8)
    ax.set_title(f"SNR map: {n_dwells} dwells (dashed: half-power beam)", fontsize=9)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])
