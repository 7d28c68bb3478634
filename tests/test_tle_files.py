"""TLE sets from a file by name: the 3- and 2-line formats, matching, errors with file and line,
the file resolved where the scenario (or the viewer's target list) is loaded, and the warning
when the elements are old."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from conftest import ROOT
from shared.physics import astro
from shared.config import ConfigError, SiteConfig
from shared.scenario import from_dict, load_scenario, resolve_target_files
from shared.physics.targets import TargetSpecError, make_track

TRUTH = (ROOT / "targets" / "thaicom4-20250901.tle").read_text().splitlines()[-3:]
STALE = (ROOT / "targets" / "thaicom4-20250802.tle").read_text().splitlines()[-3:]
EPOCH_TRUTH = 1756706400.0  # 2025-09-01 06:00 UTC
OTHER = ["ISS (ZARYA)",
         "1 25544U 98067A   25244.50000000  .00016717  00000-0  30306-3 0  9990",
         "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.50000000 12345"]


def _fix(line: str) -> str:
    return line[:68] + str(astro._tle_checksum(line))


OTHER = [OTHER[0], _fix(OTHER[1]), _fix(OTHER[2])]


def write(tmp_path: Path, name: str, lines) -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_the_shipped_sets_are_well_formed_and_dated():
    for lines in (TRUTH, STALE):
        sets = astro.parse_tle_text("\n".join(lines))
        assert len(sets) == 1 and sets[0].name == "THAICOM 4" and sets[0].norad_id == "28786"
    assert astro.tle_epoch_unix(TRUTH[1]) == EPOCH_TRUTH
    assert (EPOCH_TRUTH - astro.tle_epoch_unix(STALE[1])) / 86400 == pytest.approx(29.5)


def test_three_line_two_line_and_mixed_files_parse(tmp_path):
    text = "\n".join(["# a comment", "", *OTHER, "0 " + TRUTH[0], TRUTH[1], TRUTH[2], STALE[1], STALE[2]])
    sets = astro.parse_tle_text(text, "x.tle")
    assert [s.name for s in sets] == ["ISS (ZARYA)", "THAICOM 4", ""]
    assert [s.line_no for s in sets] == [3, 6, 9]


@pytest.mark.parametrize("name", ["THAICOM 4", "thaicom 4", "  Thaicom   4 ", "28786"])
def test_a_set_is_found_by_name_ignoring_case_and_spaces_or_by_number(tmp_path, name):
    write(tmp_path, "geo.tle", [*OTHER, *TRUTH])
    spec = resolve_target_files({"kind": "tle", "file": "geo.tle", "name": name, "max_age_days": 3},
                                tmp_path)
    assert spec == {"kind": "tle", "name": "THAICOM 4", "line1": TRUTH[1], "line2": TRUTH[2], "max_age_days": 3}
    make_track(spec, SiteConfig())  # self-contained: no file left in it


def test_of_several_sets_of_one_satellite_the_newest_is_taken(tmp_path):
    write(tmp_path, "history.tle", [*TRUTH, *STALE])
    spec = resolve_target_files({"kind": "tle", "file": "history.tle", "name": "THAICOM 4"}, tmp_path)
    assert spec["line1"] == TRUTH[1]


@pytest.mark.parametrize("lines, words", [
    ([*OTHER, "THAICOM 4", TRUTH[1][:-1] + str((int(TRUTH[1][-1]) + 1) % 10), TRUTH[2]],
     ("bad.tle:5", "checksum")),
    ([*OTHER, "some garbage", "more garbage"], ("bad.tle:5", "expected TLE lines 1 and 2 after the name 'some garbage'", "more garbage")),
    ([OTHER[2], *OTHER], ("bad.tle:1", "line 2 without its line 1")),
    ([*OTHER, "THAICOM 4"], ("bad.tle:4", "not followed by TLE lines")),
    ([*OTHER, "THAICOM 4", TRUTH[1][:60], TRUTH[2]], ("bad.tle:5", "malformed TLE line 1")),
    ([OTHER[0], OTHER[1], TRUTH[2]], ("bad.tle:2", "different satellites")),
    (["# nothing but a comment"], ("no element sets",)),
])
def test_a_bad_file_is_one_clear_error_naming_file_and_line(tmp_path, lines, words):
    write(tmp_path, "bad.tle", lines)
    with pytest.raises(ConfigError) as info:
        resolve_target_files({"kind": "tle", "file": "bad.tle", "name": "THAICOM 4"}, tmp_path)
    for w in words:
        assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"
    assert "\n" not in str(info.value)


def test_a_missing_file_or_name_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no such TLE file: .*nowhere.tle"):
        resolve_target_files({"kind": "tle", "file": "nowhere.tle", "name": "THAICOM 4"}, tmp_path)
    many = [line for k in range(12) for line in (f"SAT {k}", *OTHER[1:])]
    write(tmp_path, "many.tle", many)
    with pytest.raises(ConfigError) as info:
        resolve_target_files({"kind": "tle", "file": "many.tle", "name": "THAICOM 4"}, tmp_path)
    msg = str(info.value)
    assert "no set named 'THAICOM 4'" in msg and "'SAT 0'" in msg and "'SAT 7'" in msg
    assert "'SAT 8'" not in msg and "12 in all" in msg
    with pytest.raises(ConfigError, match="needs a 'name'"):
        resolve_target_files({"kind": "tle", "file": "many.tle"}, tmp_path)


def test_other_specs_pass_through_unchanged(tmp_path):
    for spec in ({"kind": "catalog", "name": "M33"}, {"kind": "tle", "line1": TRUTH[1], "line2": TRUTH[2]}):
        assert resolve_target_files(dict(spec), tmp_path) == spec


def _scenario(tmp_path: Path, target: str, agent: str = "") -> Path:
    p = tmp_path / "scenarios" / "s.toml"
    p.parent.mkdir(exist_ok=True)
    p.write_text(f"""[scenario]
start = 2025-09-02T20:30:00+07:00
end = 2025-09-02T21:00:00+07:00
[target]
{target}
[agent]
{agent}
""")
    return p


def test_the_scenario_loader_reads_files_relative_to_the_scenario(tmp_path):
    (tmp_path / "sats").mkdir()
    write(tmp_path / "sats", "new.tle", TRUTH)
    write(tmp_path / "sats", "old.tle", STALE)
    p = _scenario(tmp_path, 'kind = "tle"\nfile = "../sats/new.tle"\nname = "thaicom 4"',
                  'ephemeris = { kind = "tle", file = "../sats/old.tle", name = "THAICOM 4" }')
    sc = load_scenario(p)
    assert "file" not in sc.target and sc.target["line1"] == TRUTH[1]
    assert sc.ephemeris_target["line1"] == STALE[1]
    # What travels is whole: read back on another machine (no files there), it is the same scenario.
    again = from_dict(sc.to_dict(), source=sc.source)
    assert again == sc and again.ephemeris_target == sc.ephemeris_target
    # One warning, one line, for the old elements only (the new ones are 1.3 days old).
    assert len(sc.warnings) == 1 and "\n" not in sc.warnings[0]
    assert sc.warnings[0].startswith("[agent] ephemeris: TLE 'THAICOM 4': elements of 2025-08-02 18:00 UTC are 30.8 days old")
    assert again.warnings == sc.warnings


def test_scenario_errors_name_the_file_and_section(tmp_path):
    p = _scenario(tmp_path, 'kind = "tle"\nfile = "missing.tle"\nname = "X"')
    with pytest.raises(ConfigError, match=r"s\.toml: \[target\] no such TLE file"):
        load_scenario(p)
    write(tmp_path / "scenarios", "one.tle", TRUTH)
    p = _scenario(tmp_path, 'kind = "catalog"\nname = "M33"', 'ephemeris = { kind = "tle", file = "one.tle", name = "ISS" }')
    with pytest.raises(ConfigError, match=r"\[agent\] ephemeris target 'tle': no set named 'ISS'.*'THAICOM 4'"):
        load_scenario(p)
    # A file that reaches from_dict unresolved (a scenario sent without its files) is refused too.
    raw = load_scenario(_scenario(tmp_path, 'kind = "catalog"\nname = "M33"')).to_dict()
    raw["target"] = {"kind": "tle", "file": "one.tle", "name": "THAICOM 4"}
    with pytest.raises(ConfigError, match=r"\[target\] target 'tle': 'file'"):
        from_dict(raw)


def test_the_age_limit_is_a_key_of_the_spec_and_nothing_fails_when_old():
    spec = {"kind": "tle", "name": "THAICOM 4", "line1": STALE[1], "line2": STALE[2]}
    track = make_track(spec, SiteConfig())
    t = EPOCH_TRUTH + 1.5 * 86400
    assert "31.0 days old" in track.stale_warning(t) and "max_age_days 14" in track.stale_warning(t)
    assert make_track({**spec, "max_age_days": 40}, SiteConfig()).stale_warning(t) is None
    assert track.stale_warning(astro.tle_epoch_unix(STALE[1]) - 20 * 86400).count("ahead of the time") == 1
    x, y = track.xy([t])  # stale elements still propagate
    assert abs(x[0] - 21.8) < 0.2
    with pytest.raises(TargetSpecError, match="max_age_days"):
        make_track({**spec, "max_age_days": -1}, SiteConfig())


def test_the_ephemeris_service_logs_an_old_set_once(caplog):
    from ephemeris_svc.service import Ephemeris

    from shared.protocol.messages import PositionQuery

    core = Ephemeris(SiteConfig())
    spec = {"kind": "tle", "name": "THAICOM 4", "line1": STALE[1], "line2": STALE[2]}
    fresh = {"kind": "tle", "name": "THAICOM 4", "line1": TRUTH[1], "line2": TRUTH[2]}
    t = EPOCH_TRUTH + 1.5 * 86400
    with caplog.at_level(logging.WARNING, logger="ephemeris_svc.service"):
        for k in range(3):
            core.position(PositionQuery(target=spec, times=[t + 14.0 * k]))
            core.position(PositionQuery(target=fresh, times=[t + 14.0 * k]))
    stale = [r for r in caplog.records if "days old" in r.getMessage()]
    assert len(stale) == 1 and "THAICOM 4" in stale[0].getMessage()
    assert len(core.warnings) == 1


def test_the_viewer_target_list_reads_files_relative_to_itself(tmp_path):
    from viewer_svc.control import load_targets

    write(tmp_path, "geo.tle", [*OTHER, *TRUTH])
    lst = tmp_path / "list.toml"
    lst.write_text('[targets."Thaicom-4"]\nkind = "tle"\nfile = "geo.tle"\nname = "THAICOM 4"\n')
    targets = load_targets(lst, SiteConfig())
    assert targets["Thaicom-4"] == {"kind": "tle", "name": "THAICOM 4", "line1": TRUTH[1], "line2": TRUTH[2]}
    lst.write_text('[targets."Thaicom-4"]\nkind = "tle"\nfile = "geo.tle"\nname = "THAICOM 5"\n')
    with pytest.raises(ConfigError, match="targets.Thaicom-4: target 'tle': no set named 'THAICOM 5'"):
        load_targets(lst, SiteConfig())
