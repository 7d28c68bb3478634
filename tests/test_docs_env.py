"""The environment variables the docs name are the ones the code reads, with the defaults the code has
(before, docs/OPERATIONS.md said `train` and `tune` did not read $BEAMLOCK_CONNECT, which `--remote`
uses and `--help` shows)."""

from __future__ import annotations

import re

from conftest import ROOT

CODE_DIRS = ("agent_svc", "mount_svc", "sdr_svc", "ephemeris_svc", "sim_svc", "trainer_svc", "viewer_svc",
             "services", "shared", "beamlock")
# How the code reads a variable: os.environ.get("X"), os.environ["X"], os.getenv("X"), and the helpers of
# services/zenoh_conf.py (_env, _env_list) and the environment mappings built in the code.
READ = re.compile(r"""(?:environ\.get|environ\[|getenv|_env|_env_list|setdefault)\(?\s*["'](BEAMLOCK_[A-Z_]+)["']""")
NAMED = re.compile(r"`(BEAMLOCK_[A-Z_]+)`")
COMPOSE = re.compile(r"\$\{(BEAMLOCK_[A-Z_]+)")


def _code_reads() -> set[str]:
    found = set()
    for d in CODE_DIRS:
        for path in (ROOT / d).rglob("*.py"):
            found |= set(READ.findall(path.read_text(encoding="utf-8")))
    return found


def _documented() -> set[str]:
    text = (ROOT / "docs" / "OPERATIONS.md").read_text() + (ROOT / "docs" / "SECURITY.md").read_text()
    # A variable in a table row (its first two columns: the variable, or a flag and its variable).
    return {v for line in text.splitlines() if line.startswith("|")
            for v in NAMED.findall("|".join(line.split("|")[:3]))}


def _compose_vars() -> set[str]:
    return {v for f in (ROOT / "compose.yaml", ROOT / "deploy" / "compose.secure.yaml")
            for v in COMPOSE.findall(f.read_text())}


def test_every_variable_the_code_reads_is_in_a_docs_table_and_every_documented_one_is_read():
    code, docs, compose = _code_reads(), _documented(), _compose_vars()
    assert {"BEAMLOCK_CONNECT", "BEAMLOCK_SESSIONS", "BEAMLOCK_MODELS", "BEAMLOCK_USER"} <= code, code
    assert not code - docs, f"read by the code, in no table of docs/OPERATIONS.md or docs/SECURITY.md: {code - docs}"
    assert not docs - code - compose, f"documented, read by neither the code nor compose: {docs - code - compose}"


def test_the_documented_defaults_of_the_folders_are_the_codes(monkeypatch):
    from shared import paths

    text = (ROOT / "docs" / "OPERATIONS.md").read_text()
    rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `(BEAMLOCK_[A-Z_]+)` \|.*$", text, re.M)}
    for var, fn in (("BEAMLOCK_SESSIONS", paths.sessions_dir), ("BEAMLOCK_RUNS", paths.runs_dir),
                    ("BEAMLOCK_LOGS", paths.logs_dir), ("BEAMLOCK_MODELS", paths.models_dir)):
        monkeypatch.delenv(var, raising=False)
        default = fn().relative_to(ROOT).as_posix() + "/"
        assert f"default `{default}`" in rows[var], (var, default, rows[var])
        monkeypatch.setenv(var, "/elsewhere")
        assert str(fn()) == "/elsewhere"


def test_the_cli_says_what_it_says_in_the_docs_about_beamlock_connect():
    """`--help` of train and tune names $BEAMLOCK_CONNECT's endpoint as --remote's default, as the docs row does."""
    import beamlock.cli as cli

    row = next(line for line in (ROOT / "docs" / "OPERATIONS.md").read_text().splitlines()
               if line.startswith("| `BEAMLOCK_CONNECT`"))
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    for verb in ("train", "tune"):
        connect = next(a for a in sub.choices[verb]._actions if a.dest == "connect")
        assert "--remote" in connect.help and f"`{verb} --remote`" in row
        assert "do not read it" not in row
