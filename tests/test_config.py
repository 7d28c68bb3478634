"""Unit tests of shared.config (defaults and checks) and shared.scenario (scenario files)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import textwrap
from pathlib import Path

import pytest

from shared.config import (SERVO_PRESETS, Config, ConfigError, MountConfig, ReceiverConfig, SimConfig,
                           SiteConfig, load_config)
from shared.scenario import AgentConfig, Scenario, from_dict, load_scenario, replace_sim

ROOT = Path(__file__).resolve().parents[1]
PAPER_M33 = ROOT / "scenarios" / "paper-m33.toml"
RANDOM_WALK = ROOT / "scenarios" / "random-walk.toml"
T_START = dt.datetime(2025, 8, 21, 13, 0, tzinfo=dt.timezone.utc).timestamp()  # 20:00 UTC+7
FOUR_HOURS = 4 * 3600.0


# =============================================================== defaults = the paper's Table 4

def test_site_defaults_are_kmitl():
    site = SiteConfig()
    assert site.name == "kmitl"
    assert site.lat_deg == 13.730872
    assert site.lon_deg == 100.787426
    assert site.utc_offset_hours == 7.0


def test_sim_defaults_are_table4():
    sim = SimConfig()
    assert sim.servo == "table4"
    assert sim.servo_rates == (0.1, 0.1)
    assert sim.beamwidth_deg == 2.0
    assert sim.snr_acc == 0.95
    assert sim.pointing_error == 0.01
    assert sim.moving_period_s == 10.0
    assert sim.measuring_period_s == 4.0
    assert sim.dwell_s == 1.0
    assert sim.noise_profile == "paper-additive"
    assert sim.timing == "paper"


def test_servo_presets_are_the_papers_tables():
    assert SERVO_PRESETS["table4"] == {"rate_x_deg_s": 0.1, "rate_y_deg_s": 0.1}
    assert SERVO_PRESETS["table2"] == {"rate_x_deg_s": 0.15, "rate_y_deg_s": 0.30}
    assert dataclasses.replace(SimConfig(), servo="table2").servo_rates == (0.15, 0.30)


def test_load_config_with_nothing_gives_the_defaults():
    assert load_config() == Config()
    assert load_config(data={}) == Config(SiteConfig(), MountConfig(), ReceiverConfig(), SimConfig())


def test_load_config_overrides_only_what_it_names(tmp_path):
    p = write(tmp_path, """
        [sim]
        beamwidth_deg = 3.5
        servo = "table2"
        [site]
        lat_deg = -30
    """)
    cfg = load_config(p)
    assert cfg.sim.beamwidth_deg == 3.5 and isinstance(cfg.sim.beamwidth_deg, float)
    assert cfg.sim.servo_rates == (0.15, 0.30)
    assert cfg.site.lat_deg == -30.0 and cfg.site.lon_deg == 100.787426
    assert cfg.sim.snr_acc == 0.95 and cfg.mount == MountConfig()


def test_load_config_ignores_scenario_sections(tmp_path):
    p = write(tmp_path, """
        [scenario]
        name = "x"
        [target]
        kind = "catalog"
        [sim]
        snr_acc = 0.9
    """)
    assert load_config(p).sim.snr_acc == 0.9


# =============================================================== shipped scenarios

def test_paper_m33_scenario_loads():
    s = load_scenario(PAPER_M33)
    assert isinstance(s, Scenario)
    assert s.name == "paper-m33"
    assert s.t_start == T_START
    assert s.t_end - s.t_start == FOUR_HOURS
    assert s.target == {"kind": "catalog", "name": "M33"}
    assert s.seed == 1
    assert s.meta.score_from == "rise"
    assert s.config.site.lat_deg == 13.730872 and s.config.site.lon_deg == 100.787426
    assert s.sim == SimConfig()
    assert s.agent == AgentConfig()
    assert s.source == str(PAPER_M33)


def test_random_walk_scenario_takes_t0_duration_and_seed_from_the_scenario():
    s = load_scenario(RANDOM_WALK)
    assert s.t_start == T_START and s.t_end - s.t_start == FOUR_HOURS
    assert s.meta.score_from == "rise"
    assert s.agent.knowledge == "start"
    t = s.target
    assert t["kind"] == "random_walk"
    assert t["t0"] == s.t_start
    assert t["duration_s"] == FOUR_HOURS
    assert t["seed"] == s.seed == 1
    assert (t["x0_deg"], t["y0_deg"], t["sigma_v_deg_s"], t["tau_s"]) == (10.0, 20.0, 0.01, 600.0)


def test_random_walk_keeps_its_own_t0_duration_and_seed(tmp_path):
    p = write(tmp_path, SCENARIO_HEAD + """
        [target]
        kind = "random_walk"
        x0_deg = 0
        y0_deg = 0
        sigma_v_deg_s = 0.01
        tau_s = 600
        t0 = 1755780000.0
        duration_s = 600
        seed = 77
    """)
    t = load_scenario(p).target
    assert (t["t0"], t["duration_s"], t["seed"]) == (1755780000.0, 600, 77)


def test_pointing_error_scenario_loads():
    s = load_scenario(ROOT / "scenarios" / "pointing-error.toml")
    assert s.sim.pointing_model_x_deg == 0.5 and s.sim.pointing_model_y_deg == 0.0


def test_iso_strings_are_accepted_for_start_and_end(tmp_path):
    p = write(tmp_path, """
        [scenario]
        start = "2025-08-21T20:00:00+07:00"
        end = "2025-08-21T17:00:00Z"
        [target]
        kind = "fixed"
        az_deg = 125.0
        el_deg = 63.0
    """)
    s = load_scenario(p)
    assert s.t_start == T_START and s.t_end == T_START + FOUR_HOURS


# =============================================================== round trip, seeds

def test_to_dict_is_plain_and_reads_back_to_the_same_contents():
    for path in (PAPER_M33, RANDOM_WALK):
        s = load_scenario(path)
        raw = s.to_dict()
        assert set(raw) == {"scenario", "target", "agent", "site", "mount", "receiver", "sim"}
        assert isinstance(raw["scenario"]["start"], str)
        back = from_dict(raw, source=s.source)
        assert (back.t_start, back.t_end) == (s.t_start, s.t_end)
        assert back.config == s.config
        assert back.agent == s.agent
        assert back.target == s.target
        assert back.to_dict() == raw
        assert from_dict(back.to_dict(), source=s.source) == back  # a fixed point after one trip


@pytest.mark.parametrize("path", [PAPER_M33, RANDOM_WALK], ids=["paper-m33", "random-walk"])
def test_to_dict_from_dict_round_trip_gives_an_equal_scenario(path):
    s = load_scenario(path)
    assert from_dict(s.to_dict(), source=s.source) == s


def test_with_seed_changes_the_seed():
    s = load_scenario(PAPER_M33)
    s9 = s.with_seed(9)
    assert s9.seed == 9 and s.seed == 1
    assert s9.target == s.target and s9.config == s.config and s9.t_start == s.t_start
    assert s.with_seed(None) is s
    assert load_scenario(PAPER_M33, seed=5).seed == 5


def test_with_seed_changes_the_random_walks_seed():
    s = load_scenario(RANDOM_WALK)
    s7 = s.with_seed(7)
    assert s7.seed == 7 and s7.target["seed"] == 7
    assert s.target["seed"] == 1  # the original is untouched
    assert load_scenario(RANDOM_WALK, seed=3).target["seed"] == 3


def test_replace_sim_changes_only_the_sim_section():
    s = load_scenario(PAPER_M33)
    r = replace_sim(s, pointing_model_x_deg=0.5, speed=10.0)
    assert r.sim.pointing_model_x_deg == 0.5 and r.sim.speed == 10.0
    assert s.sim.pointing_model_x_deg == 0.0
    assert r.config.site == s.config.site and r.target == s.target


# =============================================================== errors name section and key

SCENARIO_HEAD = """
    [scenario]
    name = "t"
    start = 2025-08-21T20:00:00+07:00
    end = 2025-08-22T00:00:00+07:00
"""
FIXED_TARGET = """
    [target]
    kind = "fixed"
    az_deg = 125.0
    el_deg = 63.0
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def scenario_error(tmp_path: Path, text: str, *words: str) -> str:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert str(p) in msg, msg  # says which file
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"
    return msg


def test_a_valid_minimal_scenario_loads(tmp_path):
    # the base of the error cases below is itself fine
    s = load_scenario(write(tmp_path, SCENARIO_HEAD + FIXED_TARGET))
    assert s.target["kind"] == "fixed" and s.t_end - s.t_start == FOUR_HOURS


def test_unknown_section(tmp_path):
    scenario_error(tmp_path, SCENARIO_HEAD + FIXED_TARGET + "[weather]\nwind = 3\n", "unknown section", "weather")


def test_unknown_section_in_a_config_file(tmp_path):
    with pytest.raises(ConfigError, match="weather"):
        load_config(write(tmp_path, "[weather]\nwind = 3\n"))


@pytest.mark.parametrize("section, key", [("sim", "beam_width"), ("site", "latitude"), ("mount", "rate"),
                                          ("receiver", "volume"), ("agent", "policy"), ("scenario", "sed")])
def test_unknown_key(tmp_path, section, key):
    text = SCENARIO_HEAD + FIXED_TARGET + f"[{section}]\n{key} = 1\n"
    if section == "scenario":
        text = SCENARIO_HEAD + f"{key} = 1\n" + FIXED_TARGET
    scenario_error(tmp_path, text, f"[{section}]", key, "unknown")


@pytest.mark.parametrize("section, line, key", [
    ("sim", 'beamwidth_deg = "wide"', "beamwidth_deg"),
    ("sim", "snr_acc = true", "snr_acc"),
    ("sim", "moves_per_step = 2.5", "moves_per_step"),
    ("site", "lat_deg = [13.7]", "lat_deg"),
    ("receiver", 'samples_per_dwell = "2048"', "samples_per_dwell"),
    ("site", "name = 5", "name"),
])
def test_wrong_type(tmp_path, section, line, key):
    scenario_error(tmp_path, SCENARIO_HEAD + FIXED_TARGET + f"[{section}]\n{line}\n", f"[{section}]", key)


@pytest.mark.parametrize("section, line, key", [
    ("site", "lat_deg = 100.0", "lat_deg"),
    ("sim", "snr_acc = 1.5", "snr_acc"),
    ("sim", "beamwidth_deg = 0", "beamwidth_deg"),
    ("sim", "pointing_error = -0.01", "pointing_error"),
    ("receiver", "samples_per_dwell = 8", "samples_per_dwell"),
    ("mount", "rate_x_deg_s = 0", "rate_x_deg_s"),
    ("agent", "scan_radius_deg = 11", "scan_radius_deg"),
    ("scenario", "seed = -1", "seed"),
])
def test_out_of_range(tmp_path, section, line, key):
    text = SCENARIO_HEAD + FIXED_TARGET + f"[{section}]\n{line}\n"
    if section == "scenario":
        text = SCENARIO_HEAD + line + "\n" + FIXED_TARGET
    scenario_error(tmp_path, text, f"[{section}]", key, "out of range")


@pytest.mark.parametrize("line, key", [('noise_profile = "foo"', "noise_profile"), ('timing = "fast"', "timing"),
                                       ('servo = "table9"', "servo")])
def test_bad_choice(tmp_path, line, key):
    msg = scenario_error(tmp_path, SCENARIO_HEAD + FIXED_TARGET + f"[sim]\n{line}\n", "[sim]", key, "not one of")
    if key == "noise_profile":
        assert "paper-additive" in msg  # says what is allowed


def test_mount_limits_must_be_ordered(tmp_path):
    scenario_error(tmp_path, SCENARIO_HEAD + FIXED_TARGET + "[mount]\nx_min_deg = 10\nx_max_deg = 0\n", "[mount]")


@pytest.mark.parametrize("end", ["2025-08-21T19:00:00+07:00", "2025-08-21T20:00:00+07:00",
                                 "2025-08-21T13:00:00Z"])
def test_end_before_or_at_start(tmp_path, end):
    scenario_error(tmp_path, f"""
        [scenario]
        start = 2025-08-21T20:00:00+07:00
        end = {end}
    """ + FIXED_TARGET, "[scenario]", "end")


@pytest.mark.parametrize("start", ["2025-08-21T20:00:00", '"2025-08-21T20:00:00"'])
def test_datetime_without_offset(tmp_path, start):
    scenario_error(tmp_path, f"""
        [scenario]
        start = {start}
        end = 2025-08-22T00:00:00+07:00
    """ + FIXED_TARGET, "[scenario]", "start", "offset")


@pytest.mark.parametrize("start", ['"yesterday"', "2025-08-21", "1755781200"])
def test_start_that_is_not_a_datetime(tmp_path, start):
    scenario_error(tmp_path, f"""
        [scenario]
        start = {start}
        end = 2025-08-22T00:00:00+07:00
    """ + FIXED_TARGET, "[scenario]", "start")


def test_missing_start(tmp_path):
    scenario_error(tmp_path, "[scenario]\nend = 2025-08-22T00:00:00+07:00\n" + FIXED_TARGET, "[scenario]", "start")


def test_missing_target(tmp_path):
    scenario_error(tmp_path, SCENARIO_HEAD, "[target]", "missing")


def test_unknown_target_kind(tmp_path):
    scenario_error(tmp_path, SCENARIO_HEAD + '[target]\nkind = "comet"\n', "[target]", "comet")


def test_bad_target_field(tmp_path):
    scenario_error(tmp_path, SCENARIO_HEAD + '[target]\nkind = "fixed"\naz_deg = 1\nel_deg = 40\ncolour = 1\n',
                   "[target]", "colour")
    scenario_error(tmp_path, SCENARIO_HEAD + '[target]\nkind = "catalog"\nname = "M34"\n', "[target]", "M34")


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")


def test_invalid_toml(tmp_path):
    scenario_error(tmp_path, "[scenario\nname = \n", "not valid TOML")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[sim]\nsnr_acc = = 1\n", "c.toml"))


def test_section_that_is_not_a_table(tmp_path):
    scenario_error(tmp_path, "sim = 3\n" + SCENARIO_HEAD + FIXED_TARGET, "sim", "table")


def test_from_dict_rejects_a_non_map():
    with pytest.raises(ConfigError):
        from_dict([1, 2])


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_a_live_scenario_starts_now_and_ends_after_a_duration():
    import time

    from shared.scenario import from_dict, load_scenario

    raw = load_scenario(ROOT / "scenarios" / "paper-m33.toml").to_dict()
    raw["scenario"].update(start="now", end="+1.5h")
    before = time.time()
    sc = from_dict(raw)
    assert before - 1.0 <= sc.t_start <= time.time() and sc.t_end - sc.t_start == 5400.0
    # What travels (to the agent, the simulator) is absolute: the start is not "now" again later.
    assert from_dict(sc.to_dict()).t_start == sc.t_start
    for bad in ("+30", "+-3h", "+0s", "+soon"):
        raw["scenario"]["end"] = bad
        with pytest.raises(ConfigError, match=r"\[scenario\] end = .*a duration after the start"):
            from_dict(raw)


def test_the_hardware_examples_load_and_say_what_they_need():
    from shared.scenario import load_scenario

    dummy = load_scenario(ROOT / "scenarios" / "dummy-rotator.toml")
    assert dummy.config.mount.driver == "rotctld" and dummy.config.sim.dish == "telemetry"
    assert dummy.config.needs_simulator  # the sky and the receiver
    dish = load_scenario(ROOT / "deploy" / "dish.example.toml")
    assert dish.config.receiver.source == "rtlsdr" and not dish.config.needs_simulator
    assert dish.target["line1"].startswith("1 28786U")  # read from its file when loaded
    assert any("days old" in w for w in dish.warnings)  # the shipped elements are old: replace them
