"""Comparisons over seeds (beamlock/seeds.py): spreads and the paired comparison against fit, by hand."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from beamlock import seeds


@dataclass
class Step:
    error_deg: float
    scored: bool = True


@dataclass
class FakeRun:
    seed: int
    errors: list
    efficiency: float

    @property
    def steps(self):
        return [Step(e) for e in self.errors] + [Step(9.0, scored=False)]  # unscored: left out

    @property
    def summary(self):
        return {"efficiency": self.efficiency}


def test_spread_by_hand():
    s = seeds.spread([1.0, 2.0, 3.0, None, float("nan")])
    assert s == {"mean": 2.0, "sd": 1.0, "min": 1.0, "max": 3.0, "n": 3}
    assert seeds.spread([4.0])["sd"] is None and seeds.spread([]) is None


def test_a_paired_comparison_by_hand():
    fit = [FakeRun(1, [0.01, 0.03], 0.60), FakeRun(2, [0.02, 0.02], 0.62), FakeRun(3, [0.03, 0.01], 0.61)]
    other = [FakeRun(3, [0.01, 0.01], 0.90), FakeRun(1, [0.02, 0.02], 0.95), FakeRun(2, [0.01, 0.01], 0.93),
             FakeRun(4, [0.5], 0.1)]  # seed 4: fit did not run it, so it is not paired
    p = seeds.paired(other, fit)
    # MAE per seed: fit 0.02, 0.02, 0.02; other 0.02, 0.01, 0.01 -> diffs 0, -0.01, -0.01
    mae = p["mae_deg"]
    assert mae["n"] == 3 and mae["mean_diff"] == pytest.approx(-0.02 / 3)
    sd = math.sqrt(((0.02 / 3) ** 2 + 2 * (0.01 / 3) ** 2) / 2)
    half = 4.303 * sd / math.sqrt(3)
    assert mae["ci95"] == pytest.approx([-0.02 / 3 - half, -0.02 / 3 + half])
    assert mae["better"] == 2  # lower is better; a tie is not better
    eff = p["efficiency"]
    assert eff["mean_diff"] == pytest.approx((0.35 + 0.31 + 0.29) / 3) and eff["better"] == 3  # higher is better
    assert p["max_deg"]["better"] == 3  # max 0.02, 0.01, 0.01 against 0.03, 0.02, 0.03


def test_over_seeds_orders_by_seed_and_keeps_each_value():
    runs = [FakeRun(2, [0.02], 0.5), FakeRun(1, [0.04], 0.7)]
    o = seeds.over_seeds(runs)
    assert o["mae_deg"]["per_seed"] == [0.04, 0.02] and o["efficiency"]["per_seed"] == [0.7, 0.5]
    assert o["mae_deg"]["mean"] == pytest.approx(0.03)


@pytest.mark.slow
def test_bench_pairs_every_policy_with_fit_on_the_same_seeds(tmp_path):
    from beamlock import bench
    from conftest import scenario_file
    from shared.scenario import load_scenario

    short = load_scenario(scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00",
                                                            "end": "2025-08-21T23:30:00+07:00"}))
    runs = [bench.run_inprocess(short, p, s) for p in ("fit", "program") for s in (1, 2)]
    rows = {r["policy"]: r for r in bench.aggregate(runs)}
    assert "paired_vs_fit" not in rows["fit"]
    p = rows["program"]["paired_vs_fit"]
    assert p["mae_deg"]["n"] == 2 and p["efficiency"]["n"] == 2
    text = bench.format_table(list(rows.values()), {})
    assert "paired against fit" in text and "over seeds" in text
