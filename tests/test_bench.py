"""Benchmark figures: the metric functions against hand-computed values, and the stack is
faithful to the in-process environment (same steps, same errors)."""

from __future__ import annotations

import math

import pytest

from conftest import scenario_file
from beamlock import bench
from shared.physics import beam
from shared.physics.metrics import error_floor, error_stats, loss_db, on_source_efficiency
from shared.scenario import load_scenario


def test_error_stats_by_hand():
    s = error_stats([0.1, None, 0.2, 0.3, float("nan"), 0.4])
    assert s["n"] == 4
    assert s["mae_deg"] == pytest.approx(0.25)
    assert s["max_deg"] == pytest.approx(0.4)
    assert s["rms_deg"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09 + 0.16) / 4))
    assert s["sd_deg"] == pytest.approx(math.sqrt(((0.15**2) * 2 + (0.05**2) * 2) / 4))
    assert error_stats([])["mae_deg"] is None


def test_on_source_efficiency_by_hand():
    assert on_source_efficiency([1.0, 0.5, 0.25, None]) == pytest.approx(1.75 / 3)
    assert on_source_efficiency([]) is None
    assert loss_db(0.5) == pytest.approx(3.0103, abs=1e-4) and loss_db(1.0) == 0.0
    assert loss_db(None) is None and loss_db(0.0) is None


def test_a_session_reports_the_signal_it_kept(short):
    """efficiency: the true beam gain of every scan and aim dwell.  fit scans at the half-power
    circle (three of four dwells at gain 0.5, the aim at 1): (3 x 0.5 + 1) / 4 = 0.625."""
    r = bench.run_inprocess(short, "fit", 1)
    assert r.summary["efficiency"] == pytest.approx(0.625, abs=0.01)
    assert r.summary["loss_db"] == pytest.approx(-10 * math.log10(r.summary["efficiency"]))
    # The gains are those of the dwells: the aim dwells' from the recorded errors agree.
    aims = [beam.gain(s.error_deg, short.config.sim.beamwidth_deg) for s in r.steps]
    assert min(aims) > 0.99


def test_error_floor_by_hand():
    f = error_floor(0.01, 1.0, 0.95, 2.0)
    assert f["jitter_mae_deg"] == pytest.approx(0.007652)
    sd_ln = 0.05 / math.sqrt(12) / 0.975
    k = 4 * math.log(2) / 4.0
    assert f["per_step_estimate_deg"] == pytest.approx(math.sqrt(math.pi / 2) * sd_ln / (2 * k * math.sqrt(1.5)))
    assert error_floor(0.01, 2.0)["per_step_estimate_deg"] == pytest.approx(f["per_step_estimate_deg"] / 2)


@pytest.fixture
def short(tmp_path):
    return load_scenario(scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00",
                                                           "end": "2025-08-21T23:40:00+07:00"}))


@pytest.mark.slow
def test_same_seeds_same_rows(short):
    a = bench.aggregate([bench.run_inprocess(short, "fit", s) for s in (1, 2)])
    b = bench.aggregate([bench.run_inprocess(short, "fit", s) for s in (1, 2)])
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in a]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in b]
    assert a[0]["seeds"] == [1, 2] and 0 < a[0]["efficiency"] < 1
    assert a[0]["loss_db"] == pytest.approx(-10 * math.log10(a[0]["efficiency"]))


@pytest.mark.e2e
@pytest.mark.parametrize("policy", ["fit", "rl"])
def test_the_stack_is_faithful_to_the_environment(bench_stack, short, policy):
    local = bench.run_inprocess(short, policy, 3)
    remote = bench.run_on_stack(bench_stack.client(), short, policy, 3)
    assert len(local.steps) == len(remote.steps) > 40
    for a, b in zip(local.steps, remote.steps):
        assert (a.step, a.phase) == (b.step, b.phase)
        assert a.t == pytest.approx(b.t, abs=1e-6)
        assert a.aim_x_deg == pytest.approx(b.aim_x_deg, abs=1e-9)
        assert a.aim_y_deg == pytest.approx(b.aim_y_deg, abs=1e-9)
        assert a.error_deg == pytest.approx(b.error_deg, abs=1e-9)
    # The signal kept, through the stack as in process (the simulator's truth at every dwell).
    assert remote.summary["efficiency"] == pytest.approx(local.summary["efficiency"], abs=1e-12)
    assert remote.summary["loss_db"] == pytest.approx(local.summary["loss_db"], abs=1e-9)


@pytest.fixture(scope="module")
def bench_stack(module_bench):
    module_bench.router()
    for name in ("sim", "mount", "sdr", "ephemeris", "agent"):
        module_bench.service(name)
    return module_bench


@pytest.mark.slow
def test_plots_are_written_as_png(short, tmp_path):
    from beamlock import plots

    import warnings

    runs = [bench.run_inprocess(short, p, 1) for p in ("fit", "program", "steptrack")]
    rows = bench.aggregate(runs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "Tight layout not applied" and the like fail it
        files = plots.write_all(runs, rows, {short.name: short}, tmp_path / "plots")
    assert {f.name for f in files} == {"summary-mae.png", "efficiency-mae.png", f"{short.name}-trajectory.png",
                                       f"{short.name}-error.png", f"{short.name}-signal.png"}
    for f in files:
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    # Every policy that ran has a panel of its own, titled with its figures (none hides under another).
    fig, panels = plots._panels(runs, short.name)
    assert [r.policy for r, _ in panels] == ["fit", "program", "steptrack"]
    # Each step records the signal it kept, whose mean is the session's efficiency.
    kept = [s.kept for s in runs[0].steps]
    assert all(0.0 <= k <= 1.0 for k in kept)
    assert sum(kept) / len(kept) == pytest.approx(runs[0].summary["efficiency"], abs=0.02)


@pytest.mark.process
def test_bench_runs_a_scenario_at_another_peak_snr(short, tmp_path):
    """--peak-snr-db: the same scenario, seed and policy at 12 dB measure lower SNRs, and the result
    says so; a value outside the receiver's range is refused before anything runs."""
    import subprocess
    import sys

    plain = bench.bench((str(short.source),), ("fit",), 1, progress=False)
    low = bench.bench((str(short.source),), ("fit",), 1, progress=False, peak_snr_db=12.0)
    assert low["peak_snr_db"] == 12.0 and plain["peak_snr_db"] == "as in each scenario"
    assert plain["rows"][0]["mean_snr_db"] - low["rows"][0]["mean_snr_db"] > 15.0
    out = subprocess.run([sys.executable, "-m", "beamlock.cli", "bench", "--peak-snr-db", "95"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "95 is outside [-30, 80] dB" in out.stderr


@pytest.mark.process
def test_bench_runs_a_scenario_in_servo_timing(short):
    """--timing servo: each move at the axes' rates, so the session's steps last longer (fewer of
    them in the same hours) and the result says which timing it ran; an unknown one is refused."""
    import subprocess
    import sys

    plain = bench.bench((str(short.source),), ("fit",), 1, progress=False)
    servo = bench.bench((str(short.source),), ("fit",), 1, progress=False, timing="servo")
    assert servo["timing"] == "servo" and plain["timing"] == "as in each scenario"
    assert servo["rows"][0]["steps"] < 0.9 * plain["rows"][0]["steps"], (servo["rows"][0]["steps"], plain["rows"][0]["steps"])
    out = subprocess.run([sys.executable, "-m", "beamlock.cli", "bench", "--timing", "warp"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "invalid choice: 'warp'" in out.stderr


def test_bench_through_stacks_groups_the_scenarios_one_stack_can_serve():
    from beamlock.bench import PUBLIC_SCENARIOS, _scenario_path, _stack_groups
    from shared.scenario import load_scenario

    loaded = {name: load_scenario(_scenario_path(name)) for name in PUBLIC_SCENARIOS}
    groups = [list(g) for g in _stack_groups(loaded)]
    # The sidereal five share the default [site], [mount] and [receiver]; each pass has its own [mount].
    assert groups == [["paper-m33", "m33-transit", "random-walk", "random-fast", "pointing-error"],
                      ["leo-xy"], ["leo-azel"], ["meo-zenith"]]
