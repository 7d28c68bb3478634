"""The layers are a contract: `lint-imports` checks pyproject.toml's [tool.importlinter]
contracts (tools on top, services in the middle, runtime and vocabulary at the ground; no
service imports another, but the trainer may import what the agent runs)."""

from __future__ import annotations

import re

from conftest import ROOT


def test_the_import_contracts_hold(monkeypatch, capsys):
    import logging

    from importlinter.cli import lint_imports

    monkeypatch.chdir(ROOT)
    # lint-imports configures logging with dictConfig, which disables every logger that exists:
    # put them back, or later tests that read a service's log would see nothing.
    loggers = [lg for lg in logging.root.manager.loggerDict.values() if isinstance(lg, logging.Logger)]
    disabled = {lg: lg.disabled for lg in loggers}
    try:
        code = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True)
    finally:
        for lg, was in disabled.items():
            lg.disabled = was
    out = capsys.readouterr().out
    assert code == 0, out
    declared = (ROOT / "pyproject.toml").read_text().count("[[tool.importlinter.contracts]]")
    assert int(re.search(r"Contracts: (\d+) kept, 0 broken", out).group(1)) == declared >= 4, out


def test_no_service_imports_another_but_the_trainer_the_agent():
    """The same rule read straight off the sources, as a second pair of eyes on the contract."""
    services = ("agent_svc", "mount_svc", "sdr_svc", "ephemeris_svc", "sim_svc", "trainer_svc", "viewer_svc")
    found = []
    for svc in services:
        for path in (ROOT / svc).rglob("*.py"):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                m = re.match(r"\s*(?:from|import)\s+(\w+)", line)
                if m and m.group(1) in services + ("beamlock",) and m.group(1) != svc:
                    if not (svc == "trainer_svc" and m.group(1) == "agent_svc"):
                        found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)


def test_only_the_runtime_imports_zenoh():
    """Read straight off the sources: a zenoh import anywhere but services/ (the tools open their
    sessions through services.zenoh_conf.open_session)."""
    found = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in ("services", "tests", ".venv") or rel.parts[0].startswith("."):
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.match(r"\s*(?:from|import)\s+zenoh\b", line):
                found.append(f"{rel}:{n}: {line.strip()}")
    assert not found, "\n".join(found)
