"""`beamlock pointing FILE`: what a learned pointing model (agent_svc/pointing.py) holds, as text,
JSON or a plot of its samples on the sky."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agent_svc.pointing import PointingFile, describe, load
from shared.paths import sessions_dir
from shared.physics.pointing_fit import weighted_system
from shared.physics.pointing_model import DESCRIPTIONS, offsets, terms_of


def find(name: str) -> Path:
    """FILE as given, or, a bare name that is not here, the one in the sessions folder."""
    p = Path(name)
    if not p.exists() and p.parent == Path(".") and (sessions_dir() / p).exists():
        return sessions_dir() / p
    return p


def text(pf: PointingFile) -> str:
    lines = [describe(pf)]
    if pf.fit:
        f = pf.fit
        lines.append(f"{f.samples} samples used ({f.outliers} outliers left out), rms {f.rms_deg:.4f} deg per axis "
                     f"on the sky, correlation time {f.tau:.1f} samples, condition number {f.condition:.1f}")
        lines.append(f"{'term':6s} {'deg':>9s} {'+-':>8s}  meaning")
        lines.extend(f"{t:6s} {f.coefficients[t]:+9.4f} {f.std_errors[t]:8.4f}  {DESCRIPTIONS[t]}" for t in f.terms)
    for s in pf.sessions[-10:]:
        lines.append(f"session {s.get('session_id')}: {s.get('samples')} samples, {s.get('policy')} on "
                     f"{s.get('scenario')}, ended {s.get('ended')}")
    return "\n".join(lines)


def plot(pf: PointingFile, path: str | Path) -> Path:
    """The samples where the axes were, each an arrow of its measured offset on the sky, and the fit's
    residuals."""
    from beamlock.plots import _plt, _save

    plt = _plt()
    g = pf.geometry
    a1, a2, d1, d2 = pf.samples.arrays()
    names = ("X", "Y") if g == "xy" else ("Az", "El")
    terms = pf.fit.terms if pf.fit else terms_of(g)[:1]
    _, b = weighted_system(g, a1, a2, d1, d2, terms)  # the offsets on the sky, along each axis' motion
    sky = b.reshape(-1, 2)
    fig, (ax, rx) = plt.subplots(1, 2, figsize=(11, 5))
    mag = np.hypot(sky[:, 0], sky[:, 1])
    ax.plot(a1, a2, ".", ms=1.5, color="0.6")
    every = slice(None, None, max(len(a1) // 60, 1))  # about 60 arrows, so that tracks stay readable
    q = ax.quiver(a1[every], a2[every], sky[every, 0], sky[every, 1], mag[every], cmap="viridis", angles="xy",
                  scale_units="xy", scale=max(float(mag.max()), 1e-6) / 6.0, width=0.004)
    fig.colorbar(q, ax=ax, label="measured offset on the sky (deg)")  # the longest arrow: 6 deg of the plot
    ax.set_xlabel(f"{names[0]} (deg)")
    ax.set_ylabel(f"{names[1]} (deg)")
    ax.set_title(f"{pf.path.name}: {len(pf.samples)} samples, {len(pf.samples.sessions)} sessions")
    ax.grid(alpha=0.3)
    if pf.fit:
        m1, m2 = offsets(g, a1, a2, pf.fit.coefficients)
        _, bm = weighted_system(g, a1, a2, np.asarray(m1), np.asarray(m2), terms)
        res = (sky - bm.reshape(-1, 2)) * 1000.0
        rx.plot(res[:, 0], res[:, 1], ".", ms=3, alpha=0.6)
        rx.set_title(f"residuals of the fit (rms {pf.fit.rms_deg * 1000:.1f} mdeg per axis)")
    else:
        rx.set_title("no fit yet")
    rx.set_xlabel(f"along {names[0]} (mdeg on the sky)")
    rx.set_ylabel(f"along {names[1]} (mdeg on the sky)")
    rx.set_aspect("equal", adjustable="datalim")
    rx.grid(alpha=0.3)
    return _save(fig, Path(path))


def main(name: str, plot_path: str | None = None, as_json: bool = False) -> str:
    pf = load(find(name))
    if plot_path:
        plot(pf, plot_path)
    if as_json:
        import json

        return json.dumps({k: v for k, v in pf.to_dict().items() if k != "samples"} | {"samples": len(pf.samples)})
    return text(pf)
