"""Benchmark plots as PNG, the way the paper shows them (Fig. 13-16, 20) plus a summary chart."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shared.protocol.policies import NAMES

# Grey is for what is not a policy (unscored steps, perfect pointing): no policy is drawn in it.
COLOURS = dict(zip(NAMES, ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:pink",
                           "tab:olive", "tab:cyan")))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _hours(steps, t0: float) -> np.ndarray:
    return (np.array([s.t for s in steps]) - t0) / 3600.0


def _panels(runs, scenario: str, *, height: float = 2.3, width: float = 4.2, sharex=True, sharey=True,
            square=False):
    """One panel per policy that ran the scenario (every one: a line hidden under another's is a
    panel of its own), on shared axes so the panels compare; (fig, [(run, ax)]) in the policies' order."""
    plt = _plt()
    mine = sorted((r for r in runs if r.scenario == scenario), key=lambda r: NAMES.index(r.policy)
                  if r.policy in NAMES else len(NAMES))
    n = max(len(mine), 1)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, (width if square else height) * rows),
                             sharex=sharex, sharey=sharey, squeeze=False, layout="constrained")
    flat = list(axes.flat)
    for ax in flat[len(mine):]:
        ax.set_visible(False)
    return fig, list(zip(mine, flat))


def _title(ax, r) -> None:
    s = r.summary
    bits = [f"MAE {s['mae_deg']:.4f} deg" if s.get("mae_deg") is not None else "",
            f"efficiency {s['efficiency']:.3f}" if s.get("efficiency") is not None else ""]
    ax.set_title(f"{r.policy}: " + ", ".join(b for b in bits if b), fontsize=9)


def trajectory(runs, scenario: str, path: Path) -> Path:
    """Where each policy aimed, as offsets from the true target (X and Y, millidegrees): one panel a
    policy, each square on its own scale (they differ twentyfold), with a circle at the policy's MAE
    (paper Fig. 13/15 drew every track on one chart, where the policies hid the true track and each
    other)."""
    fig, panels = _panels(runs, scenario, square=True, width=3.4, sharex=False, sharey=False)
    for r, ax in panels:
        pts = [(s.aim_x_deg - s.true_x_deg, s.aim_y_deg - s.true_y_deg, s.scored) for s in r.steps
               if s.true_x_deg is not None and s.true_y_deg is not None]
        half = 1.0
        if pts:
            dx, dy, scored = (1e3 * np.array(v) if i < 2 else np.array(v) for i, v in enumerate(zip(*pts)))
            ax.plot(dx[~scored], dy[~scored], ".", ms=2, color="0.75", label="not scored (acquiring)")
            ax.plot(dx[scored], dy[scored], ".", ms=2.5, color=COLOURS.get(r.policy), label="scored steps")
            half = 1.15 * max(np.percentile(np.hypot(dx[scored], dy[scored]), 99) if scored.any() else 0.0, 1e-3)
        mae = r.summary.get("mae_deg")
        if mae:
            t = np.linspace(0, 2 * np.pi, 100)
            ax.plot(1e3 * mae * np.cos(t), 1e3 * mae * np.sin(t), "--", color="k", lw=0.8, label="radius = its MAE")
        ax.axhline(0, color="k", lw=0.5)
        ax.axvline(0, color="k", lw=0.5)
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
        ax.set_xlabel("aim - true X (mdeg)", fontsize=8)
        ax.set_ylabel("aim - true Y (mdeg)", fontsize=8)
        ax.tick_params(labelsize=7)
        _title(ax, r)
    for _, ax in panels[:1]:
        ax.legend(fontsize=6, markerscale=3, loc="upper right")
    fig.suptitle(f"{scenario}: where each policy aimed, from the true target (each panel its own scale, "
                 "99 % of the scored steps in view)", fontsize=10)
    return _save(fig, path)


def error_over_time(runs, scenario: str, t0: float, path: Path) -> Path:
    """Pointing error against time, one panel a policy on one log scale (paper Fig. 14/16)."""
    fig, panels = _panels(runs, scenario)
    for r, ax in panels:
        e = np.array([s.error_deg if s.error_deg is not None else np.nan for s in r.steps])
        ax.plot(_hours(r.steps, t0), e, lw=0.7, color=COLOURS.get(r.policy))
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.set_xlabel("time since the scenario's start (h)", fontsize=8)
        ax.set_ylabel("pointing error (deg)", fontsize=8)
        _title(ax, r)
    fig.suptitle(f"{scenario}: pointing error at each step")
    return _save(fig, path)


def signal_over_time(runs, scenario: str, t0: float, path: Path) -> Path:
    """The signal each step kept (the mean beam gain over its scan and aim dwells: 1 is every dwell
    on axis) against time, one panel a policy on one scale, with the session's efficiency.  What
    scanning costs shows here, where the aim SNR (paper Fig. 20) hid it: three policies sat in one
    0.1 dB band of receiver noise, one under another."""
    fig, panels = _panels(runs, scenario)
    for r, ax in panels:
        c = COLOURS.get(r.policy)
        kept = np.array([s.kept if getattr(s, "kept", None) is not None else np.nan for s in r.steps])
        if np.isfinite(kept).any():
            ax.plot(_hours(r.steps, t0), kept, lw=0.7, color=c, label="each step")
        eff = r.summary.get("efficiency")
        if eff is not None:
            ax.axhline(eff, color=c, ls="--", lw=1, label=f"efficiency {eff:.3f}")
        ax.axhline(0.625, color="0.6", ls=":", lw=0.8, label="the paper's scan (0.625)")
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
        ax.set_xlabel("time since the scenario's start (h)", fontsize=8)
        ax.set_ylabel("signal kept (fraction)", fontsize=8)
        ax.legend(fontsize=7, loc="lower right")
        _title(ax, r)
    fig.suptitle(f"{scenario}: the signal each step kept, its scan dwells and its aim (1 = on axis)")
    return _save(fig, path)


def summary(rows, path: Path) -> Path:
    """MAE by policy and scenario (log scale), the paper's figures as stars."""
    plt = _plt()
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(7, 1.6 * len(scenarios)), 4.2), layout="constrained")
    width = 0.8 / len(policies)
    for j, pol in enumerate(policies):
        xs, ys = [], []
        for i, sc in enumerate(scenarios):
            row = next((r for r in rows if r["scenario"] == sc and r["policy"] == pol), None)
            if row and row["mae_deg"]:
                xs.append(i + (j - (len(policies) - 1) / 2) * width)
                ys.append(row["mae_deg"])
                if row.get("paper"):
                    ax.plot(xs[-1], row["paper"]["mae_deg"], "*", color="k", ms=10)
        ax.bar(xs, ys, width=width, color=COLOURS.get(pol), label=pol)
    ax.plot([], [], "*", color="k", label="the paper")
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_yscale("log")
    ax.set_ylabel("MAE of the pointing error (deg)")
    ax.set_title("MAE by policy and scenario")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(alpha=0.3, axis="y", which="both")
    return _save(fig, path)


MARKERS = "osD^vPX*"


def efficiency_against_mae(rows, path: Path, scenarios_by_name: dict | None = None) -> Path:
    """The signal kept against the pointing error: every policy a point per scenario (the row's
    figures over its seeds).  Up and to the left is better.  A random-walk scenario also gets the
    Kalman frontier of what scan-and-aim trackers can trade there (shared/physics/tracking_bound.py)."""
    from shared.physics.tracking_bound import scenario_frontier

    plt = _plt()
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, ax = plt.subplots(figsize=(7.5, 4.8), layout="constrained")
    walks = [(n, sc) for n, sc in (scenarios_by_name or {}).items() if n in scenarios]
    for style, (name, sc) in zip(("--", "-.", ":"), [w for w in walks if scenario_frontier(w[1])]):
        points = scenario_frontier(sc, np.linspace(0.25, 1.1, 30))
        ax.plot([p.mae_deg for p in points], [p.efficiency for p in points], style, color="0.35", lw=1,
                label=f"{name}: Kalman frontier")
    for r in rows:
        if r.get("mae_deg") and r.get("efficiency") is not None:
            ax.plot(r["mae_deg"], r["efficiency"], MARKERS[scenarios.index(r["scenario"]) % len(MARKERS)],
                    color=COLOURS.get(r["policy"]), ms=7, alpha=0.85)
    for pol in dict.fromkeys(r["policy"] for r in rows):
        ax.plot([], [], "s", color=COLOURS.get(pol), label=pol)
    for i, sc in enumerate(scenarios):
        ax.plot([], [], MARKERS[i % len(MARKERS)], color="0.4", label=sc)
    ax.axhline(0.625, color="0.6", ls=":", lw=1)
    ax.text(0.01, 0.632, "the paper's scan at the half-power circle", fontsize=7, color="0.4",
            transform=ax.get_yaxis_transform())
    ax.set_xscale("log")
    ax.set_xlabel("MAE of the pointing error (deg)")
    ax.set_ylabel("efficiency: the signal kept")
    ax.set_title("Signal kept against pointing error")
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def write_all(runs, rows, scenarios: dict, directory: str | Path) -> list[Path]:
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    first_seed = [r for r in runs if r.seed == min(x.seed for x in runs)]
    out = [summary(rows, d / "summary-mae.png"), efficiency_against_mae(rows, d / "efficiency-mae.png", scenarios)]
    for name, sc in scenarios.items():
        out.append(trajectory(first_seed, name, d / f"{name}-trajectory.png"))
        out.append(error_over_time(first_seed, name, sc.t_start, d / f"{name}-error.png"))
        out.append(signal_over_time(first_seed, name, sc.t_start, d / f"{name}-signal.png"))
    return out


def _save(fig, path: Path) -> Path:
    if fig.get_layout_engine() is None:  # the bench's figures lay themselves out (constrained); others, here
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
