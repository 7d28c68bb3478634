"""Comparisons over seeds: each seed's figures, their mean and spread, and every policy paired
against a reference policy on the same scenario and seeds.

A seed fixes every random draw of the simulated world in the order the hardware is asked, so two
policies run on one scenario and seed meet the same source track, and the same noise for as long
as they ask for the same dwells.  Differences paired by seed therefore cancel what the seeds share,
and their spread is what tells a real difference from luck: the mean difference, a 95 % interval
(Student's t on the n - 1 degrees of freedom), and on how many seeds the policy did better.
"""

from __future__ import annotations

import math

import numpy as np

from shared.physics.metrics import error_stats

# name -> (what it is, whether a larger value is better)
METRICS = {"mae_deg": ("MAE", False), "max_deg": ("max", False), "efficiency": ("eff", True)}
REFERENCE = "fit"
# Student's t, 97.5 % quantile, by degrees of freedom (beyond 30: the normal 1.96 is within 4 %).
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042]


def t975(dof: int) -> float:
    return _T975[dof - 1] if 1 <= dof <= len(_T975) else 1.96


def seed_figures(run) -> dict[str, float | None]:
    """One session's figures: MAE and max over its scored steps, and its efficiency."""
    stats = error_stats([s.error_deg for s in run.steps if s.scored])
    return {"mae_deg": stats["mae_deg"], "max_deg": stats["max_deg"], "efficiency": run.summary.get("efficiency")}


def spread(values) -> dict | None:
    """Mean, sample sd (n - 1; None for one value), min and max of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else None,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def paired(policy_runs: list, reference_runs: list) -> dict[str, dict | None]:
    """Per metric, policy minus reference over the seeds both ran: mean, 95 % interval, better count."""
    ref = {r.seed: seed_figures(r) for r in reference_runs}
    out = {}
    for metric, (_, larger_better) in METRICS.items():
        diffs, better = [], 0
        for r in sorted(policy_runs, key=lambda r: r.seed):
            a, b = seed_figures(r)[metric], ref.get(r.seed, {}).get(metric)
            if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
                continue
            diffs.append(a - b)
            better += (a > b) if larger_better else (a < b)
        if not diffs:
            out[metric] = None
            continue
        d = np.asarray(diffs)
        half = t975(d.size - 1) * float(d.std(ddof=1)) / math.sqrt(d.size) if d.size > 1 else None
        mean = float(d.mean())
        out[metric] = {"mean_diff": mean, "ci95": [mean - half, mean + half] if half is not None else None,
                       "better": int(better), "n": int(d.size)}
    return out


def over_seeds(runs: list) -> dict[str, dict | None]:
    """Each metric's spread over the runs' seeds, and the per-seed values (ordered by seed)."""
    figs = [seed_figures(r) for r in sorted(runs, key=lambda r: r.seed)]
    return {m: (spread([f[m] for f in figs]) or {}) | {"per_seed": [f[m] for f in figs]} for m in METRICS}


def format_seeds(rows: list[dict]) -> list[str]:
    """The per-seed spread and the paired comparison, for rows over several seeds."""
    many = [r for r in rows if len(r["seeds"]) > 1]
    if not many:
        return []

    def pm(s, fmt):
        if not s or s.get("mean") is None:
            return "-"
        return format(s["mean"], fmt) + (" ± " + format(s["sd"], fmt) if s.get("sd") is not None else "")

    out = [f"over seeds (mean ± sd of each seed's figure, {len(many[0]['seeds'])} seeds)",
           f"{'scenario':<15} {'policy':<10} {'MAE':>17} {'max':>15} {'eff':>15}"]
    for r in many:
        s = r["over_seeds"]
        out.append(f"{r['scenario']:<15} {r['policy']:<10} {pm(s['mae_deg'], '.4f'):>17} {pm(s['max_deg'], '.3f'):>15} "
                   f"{pm(s['efficiency'], '.3f'):>15}")
    vs = [r for r in many if r.get("paired_vs_fit")]
    if vs:
        out += ["", f"paired against {REFERENCE} (the same seeds): policy - {REFERENCE}, mean [95 % interval], "
                    "seeds on which the policy did better"]
        for r in vs:
            cells = []
            for metric, (label, _) in METRICS.items():
                p = r["paired_vs_fit"].get(metric)
                if p is None:
                    cells.append(f"{label} -")
                    continue
                fmt = "+.4f" if metric == "mae_deg" else "+.3f"
                ci = f" [{format(p['ci95'][0], fmt)}, {format(p['ci95'][1], fmt)}]" if p["ci95"] else ""
                cells.append(f"{label} {format(p['mean_diff'], fmt)}{ci} {p['better']}/{p['n']}")
            out.append(f"{r['scenario']:<15} {r['policy']:<10} " + "   ".join(cells))
    return out
