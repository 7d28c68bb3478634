"""Every flag of the CLI and of the services takes only what it can use: a number outside its range, a
port past 65535, an endpoint that is not one is refused by argparse before anything starts, in one line
that names the flag and what it takes, exit status 2 (services/flags.py).  Before, `--viewer-port 99999`
hung the viewer, `train --eval-every 0` ended in a ZeroDivisionError traceback, `train --timesteps -5`
wrote a run, `--speed -5` ran unpaced and `--connect nonsense` looked for a router at "nonsense"."""

from __future__ import annotations

import argparse
import importlib

import pytest

from beamlock.cli import build_parser
from services.flags import FlagParser, _Type, endpoint, integer, port, real

SERVICE_MAINS = ("agent_svc", "ephemeris_svc", "mount_svc", "sdr_svc", "sim_svc", "trainer_svc", "viewer_svc",
                 "trainer_svc.study", "trainer_svc.worker")


def _parsers():
    """(how to call it, parser) for every command line: each `beamlock` verb, each service's main, the tools."""
    root = build_parser()
    sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    for verb, parser in sub.choices.items():
        yield f"beamlock {verb}", parser
    from services.runtime import base_parser

    for module in SERVICE_MAINS:
        spec = importlib.import_module(f"{module}.__main__").SERVICE
        p = base_parser(spec.name, spec.description)
        if spec.extra_args:
            spec.extra_args(p)
        yield f"python -m {module}", p
    from beamlock import certs

    yield "beamlock certs", certs.build_parser()


def _options():
    for where, parser in _parsers():
        for action in parser._actions:
            if action.option_strings and action.nargs != 0 and not isinstance(action, argparse._HelpAction):
                yield where, parser, action


def test_every_number_and_endpoint_flag_declares_what_it_takes():
    """A flag typed plain int or float takes any number: each one has its range (services/flags.py)."""
    loose = [f"{where} {a.option_strings[0]}" for where, _, a in _options() if a.type in (int, float)]
    assert not loose, f"flags without a range: {loose}"
    connects = [(where, a) for where, _, a in _options() if a.dest in ("connect", "listen")]
    assert len(connects) >= 10 and all(isinstance(a.type, endpoint) for _, a in connects), connects


CASES = [(where, parser, a, bad) for where, parser, a in _options() if isinstance(a.type, _Type) for bad in a.type.bad]


@pytest.mark.parametrize("where,parser,action,bad", CASES,
                         ids=[f"{w}{a.option_strings[0]}={b}" for w, _, a, b in CASES])
def test_a_bad_value_is_one_line_naming_the_flag_and_exit_2(where, parser, action, bad, capsys):
    flag = action.option_strings[-1] if action.option_strings[-1].startswith("--") else action.option_strings[0]
    assert isinstance(parser, FlagParser), f"{where}: its parser prints argparse's usage block"
    with pytest.raises(SystemExit) as info:
        parser.parse_args([f"{flag}={bad}"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert flag in err and ("must be" in err or "not an endpoint" in err), err
    assert "Traceback" not in err


def test_each_default_is_within_its_own_range():
    for where, _, a in _options():
        if isinstance(a.type, _Type) and a.default is not None and not isinstance(a.default, list):
            assert a.type(str(a.default)) == a.default, (where, a.option_strings, a.default)


def test_the_types_themselves():
    assert integer(1)("5") == 5 and port()("0") == 0 and real(0.0, open_lo=True)("0.5") == 0.5
    assert endpoint()("tcp/[::1]:7447") == "tcp/[::1]:7447" and endpoint(listen=True)("tcp/0.0.0.0:0")
    for t, text in ((integer(1), "0"), (port(allow_zero=False), "0"), (real(0.0, open_lo=True), "0"),
                    (real(-90.0, 90.0), "nan"), (endpoint(), "tcp/h:0"), (endpoint(), "quic/h:1")):
        with pytest.raises(argparse.ArgumentTypeError):
            t(text)


def test_an_endpoint_in_the_environment_is_checked_too(monkeypatch):
    from services.zenoh_conf import zenoh_settings

    monkeypatch.setenv("BEAMLOCK_CONNECT", "nonsense")
    with pytest.raises(ValueError, match=r"\$BEAMLOCK_CONNECT: not an endpoint: 'nonsense'"):
        zenoh_settings()
