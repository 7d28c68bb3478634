"""scenarios/thaicom4.toml, the paper's live comparison in simulation: the truth from one TLE, the
tracker's ephemeris from one a month older, and a pointing-model error.  Open loop (`program`)
loses what the pointing error costs; the closed-loop policies get within 0.3 dB of perfect
pointing (the issue's "done when").  In process, plus one session through the services on the
in-memory bus to show the agent sends its own ephemeris, not the truth."""

from __future__ import annotations

import logging

import pytest

from beamlock import bench
from beamlock.inprocess import run_inprocess
from conftest import ROOT, SITE
from shared.physics import coords
from shared.scenario import from_dict, load_scenario
from shared.physics.targets import make_track

PATH = ROOT / "scenarios" / "thaicom4.toml"
CLOSED_LOOP = ("fit", "steptrack", "rl", "rl-paper")  # the learned ones at its 0.18 deg beam (Codec.scaled)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(PATH)


@pytest.fixture(scope="module")
def result():
    return bench.bench(("thaicom4",), ("program", *CLOSED_LOOP), progress=False)


@pytest.fixture(scope="module")
def rows(result):
    return {r["policy"]: r for r in result["rows"]}


def test_the_scenario_is_self_contained_and_warns_about_the_old_elements(scenario):
    assert scenario.target["kind"] == scenario.ephemeris_target["kind"] == "tle"
    assert "file" not in scenario.target and "file" not in scenario.ephemeris_target
    assert scenario.target["line1"] != scenario.ephemeris_target["line1"]
    assert from_dict(scenario.to_dict(), source=scenario.source) == scenario
    assert len(scenario.warnings) == 1 and "30.8 days old" in scenario.warnings[0]


def test_the_old_elements_are_a_fraction_of_a_degree_off(scenario):
    truth = make_track(scenario.target, scenario.config.site)
    stale = make_track(scenario.ephemeris_target, scenario.config.site)
    t = [scenario.t_start, 0.5 * (scenario.t_start + scenario.t_end), scenario.t_end]
    sep = coords.separation_deg(*stale.xy(t), *truth.xy(t))
    assert all(0.06 < s < 0.09 for s in sep), sep
    # The paper's measured pointing of Thaicom-4 (x = 21.86, y = -16.28), to a few hundredths.
    x, y = truth.xy_at(t[1])
    assert (x, y) == pytest.approx((21.86, -16.28), abs=0.06)


def test_other_scenarios_track_their_own_target():
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        sc = load_scenario(path)
        if not sc.name.startswith("thaicom4"):  # thaicom4 and its scintillating copy
            assert sc.agent.ephemeris == {} and sc.ephemeris_target == sc.target, path.name


@pytest.mark.slow
def test_every_session_ends(rows):
    assert set(rows) == {"program", *CLOSED_LOOP}
    assert all(r["phases"] == ["DONE"] and r["steps"] > 100 for r in rows.values())


@pytest.mark.slow
def test_the_figures_are_near_the_papers(rows):
    # Calibrated so (the scenario's comment): perfect pointing gives the paper's RL mean, and
    # the program track loses what the paper's did.
    for r in rows.values():
        assert r["perfect_snr_db"] == pytest.approx(28.84, abs=0.1)
        assert r["paper_snr_db"] == (24.26 if r["policy"] == "program" else 28.84)
    assert rows["program"]["mean_snr_db"] == pytest.approx(24.26, abs=0.3)
    assert rows["program"]["mae_deg"] == pytest.approx(0.11, abs=0.01)


@pytest.mark.slow
def test_closed_loop_is_within_a_third_of_a_db_of_perfect_pointing_and_beats_program_by_its_loss(rows):
    program = rows["program"]
    program_loss = program["perfect_snr_db"] - program["mean_snr_db"]
    assert 4.0 < program_loss < 5.2
    for policy in CLOSED_LOOP:
        r = rows[policy]
        assert r["perfect_snr_db"] - r["mean_snr_db"] < 0.3, policy
        gain = r["mean_snr_db"] - program["mean_snr_db"]
        assert gain == pytest.approx(program_loss, abs=0.3), policy
        assert r["mae_deg"] < 0.03, policy


@pytest.mark.slow
def test_bench_prints_the_comparison_with_the_paper(result):
    text = bench.format_table(result["rows"], result["floor"])
    block = text[text.index("thaicom4: mean SNR"):].splitlines()
    program = next(line for line in block if line.split()[0] == "program")
    fit = next(line for line in block if line.split()[0] == "fit")
    assert "24.26" in program and "programmed (TLE) tracking" in program
    assert "28.84" in fit and "RL tracking" in fit


@pytest.mark.slow
def test_the_agent_service_sends_the_trackers_ephemeris_not_the_truth(memory, tmp_path, scenario, caplog):
    """Through the services: the agent asks the ephemeris service for [agent] ephemeris (so program
    is off by the stale elements), and the session is the in-process one, step for step."""
    from beamlock.client import run_track
    raw = scenario.to_dict()
    raw["site"]["name"] = SITE
    on_site = from_dict(raw)
    config = tmp_path / "receiver.toml"
    config.write_text(f"[site]\nname = \"{SITE}\"\n[receiver]\npeak_snr_db = {scenario.config.receiver.peak_snr_db}\n")
    memory.service("sim", "--speed", "0")
    memory.service("mount", "--config", str(config))
    memory.service("sdr", "--config", str(config))
    memory.service("ephemeris")
    memory.service("agent", "--sessions", str(tmp_path / "sessions"))
    with caplog.at_level(logging.WARNING, logger="ephemeris_svc.service"):
        stack = run_track(memory.transport(), on_site, "program", 1, show_status=False)
    local = run_inprocess(on_site, "program", 1)
    assert stack["phase"] == "DONE", stack["message"]
    assert stack["scored_steps"] == local["scored_steps"]
    assert stack["mae_deg"] == pytest.approx(local["mae_deg"], abs=1e-9)
    assert stack["mean_snr_db"] == pytest.approx(local["mean_snr_db"], abs=1e-9)
    assert stack["mae_deg"] == pytest.approx(0.11, abs=0.01)
    # The ephemeris service logged the old elements, once for the session's ~230 queries.
    assert len([r for r in caplog.records if "30.8 days old" in r.getMessage()]) == 1


def test_the_cli_prints_the_stale_elements_warning_once(capsys, scenario):
    from beamlock import cli

    args = cli.build_parser().parse_args(["bench", "--scenarios", "thaicom4", "--policies", "program", "-q"])
    assert args.fn(args) == 0  # (main() would also set this process's signal handlers)
    out, err = capsys.readouterr()
    assert "programmed (TLE) tracking" in out
    assert [line for line in err.splitlines() if "days old" in line] == [
        f"beamlock bench: thaicom4: warning: {scenario.warnings[0]}"]
    cli._print_warnings(scenario)  # what `beamlock track` and `up` print after loading the scenario
    assert capsys.readouterr().err == f"beamlock: warning: {scenario.warnings[0]}\n"
