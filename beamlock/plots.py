"""Benchmark plots as PNG, the way the paper shows them (Fig. 13-16, 20) plus a summary chart."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shared.protocol.policies import NAMES

COLOURS = dict(zip(NAMES, ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:gray", "tab:brown",
                           "tab:pink", "tab:olive", "tab:cyan")))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _hours(steps, t0: float) -> np.ndarray:
    return (np.array([s.t for s in steps]) - t0) / 3600.0


def trajectory(runs, scenario: str, path: Path) -> Path:
    """X-Y of the true target and of the aims of each policy (paper Fig. 13/15)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    truth_drawn = False
    for r in runs:
        if r.scenario != scenario:
            continue
        if not truth_drawn:
            ax.plot([s.true_x_deg for s in r.steps], [s.true_y_deg for s in r.steps], "k-", lw=2.5, alpha=0.35,
                    label="true target")
            truth_drawn = True
        ax.plot([s.aim_x_deg for s in r.steps], [s.aim_y_deg for s in r.steps], ".", ms=2.5,
                color=COLOURS.get(r.policy), label=f"aim, {r.policy} (seed {r.seed})")
    ax.set_xlabel("X (deg, secondary axis, east-west)")
    ax.set_ylabel("Y (deg, primary axis, north-south)")
    ax.set_title(f"{scenario}: true and aimed positions")
    ax.legend(fontsize=8, markerscale=4)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def error_over_time(runs, scenario: str, t0: float, path: Path) -> Path:
    """Pointing error against time (paper Fig. 14/16)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in runs:
        if r.scenario != scenario:
            continue
        e = [s.error_deg for s in r.steps]
        ax.plot(_hours(r.steps, t0), e, lw=0.8, color=COLOURS.get(r.policy), label=f"{r.policy} (seed {r.seed})")
    ax.set_yscale("log")
    ax.set_xlabel("time since the scenario's start (h)")
    ax.set_ylabel("pointing error (deg)")
    ax.set_title(f"{scenario}: pointing error")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def snr_over_time(runs, scenario: str, t0: float, path: Path) -> Path:
    """Aim-dwell SNR of closed-loop and programmed tracking, with their means dashed (paper Fig. 20)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in runs:
        if r.scenario != scenario or r.policy not in ("fit", "rl", "program"):
            continue
        snr = np.array([s.aim_snr_db for s in r.steps])
        c = COLOURS.get(r.policy)
        ax.plot(_hours(r.steps, t0), snr, lw=0.8, color=c, label=f"{r.policy} (mean {snr.mean():.2f} dB)")
        ax.axhline(snr.mean(), color=c, ls="--", lw=1)
    ax.set_xlabel("time since the scenario's start (h)")
    ax.set_ylabel("SNR at the aim point (dB)")
    ax.set_title(f"{scenario}: SNR, closed loop against programmed tracking")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def summary(rows, path: Path) -> Path:
    """MAE by policy and scenario (log scale), the paper's figures as stars."""
    plt = _plt()
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(7, 1.6 * len(scenarios)), 4.2))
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
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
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
        out.append(snr_over_time(first_seed, name, sc.t_start, d / f"{name}-snr.png"))
    return out


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
