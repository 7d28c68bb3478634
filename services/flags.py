"""The CLI's flag types: every number has its range, every endpoint its form, checked by argparse
before anything starts, and a bad value is one line that names the flag and what it takes (exit 2).

    up.add_argument("--viewer-port", type=port(), ...)        # beamlock up: error: argument --viewer-port:
                                                               #   must be a port 0-65535, got 99999
    tn.add_argument("--eval-every", type=integer(1), ...)
    tr.add_argument("--speed", type=real(0.0, open_lo=True))  # more than 0

Each type carries `bad`, values it refuses (tests/test_flags.py drives every flag of the CLI with them).
"""

from __future__ import annotations

import argparse
import math

INT_MAX = 2**63 - 1


class FlagParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block before it), exit 2;
    its sub-commands' parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Type:
    """A flag type: a callable argparse converts each value with, naming the range in its refusal."""

    bad: tuple[str, ...] = ()
    what = "a value"

    def __call__(self, text: str):
        raise NotImplementedError

    def __repr__(self) -> str:  # argparse names a type in some messages
        return self.what


class integer(_Type):
    def __init__(self, lo: int = 0, hi: int = INT_MAX):
        self.lo, self.hi = lo, hi
        self.what = f"an integer {lo}-{hi}" if hi < INT_MAX else f"an integer {lo} or more"
        self.bad = (str(lo - 1), "1.5", "x") + ((str(hi + 1),) if hi < INT_MAX else ())

    def __call__(self, text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {self.what}, got {text!r}") from None
        if not self.lo <= value <= self.hi:
            raise argparse.ArgumentTypeError(f"must be {self.what}, got {value}")
        return value


class port(integer):
    def __init__(self, allow_zero: bool = True):
        super().__init__(0 if allow_zero else 1, 65535)
        self.what = f"a port {self.lo}-65535" + (" (0: a free one)" if allow_zero else "")


class real(_Type):
    def __init__(self, lo: float = -math.inf, hi: float = math.inf, open_lo: bool = False):
        self.lo, self.hi, self.open_lo = lo, hi, open_lo
        low = (f"more than {lo:g}" if open_lo else f"{lo:g} or more") if lo > -math.inf else ""
        high = f"at most {hi:g}" if hi < math.inf else ""
        self.what = "a number" + (f" {low}" if low else "") + (" and" if low and high else "") + \
            (f" {high}" if high else "")
        bad = ["nan", "inf", "x"]
        if lo > -math.inf:
            bad.append(f"{lo:g}" if open_lo else f"{lo - max(1.0, abs(lo)):g}")
        if hi < math.inf:
            bad.append(f"{hi + max(1.0, abs(hi)):g}")
        self.bad = tuple(bad)

    def __call__(self, text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {self.what}, got {text!r}") from None
        if not math.isfinite(value) or value < self.lo or value > self.hi or (self.open_lo and value == self.lo):
            raise argparse.ArgumentTypeError(f"must be {self.what}, got {text}")
        return value


class endpoint(_Type):
    """A router endpoint, tcp/HOST:PORT or tls/HOST:PORT (to listen on: port 0 is a free one)."""

    what = "an endpoint tcp/HOST:PORT or tls/HOST:PORT"

    def __init__(self, listen: bool = False):
        self.lowest = 0 if listen else 1
        self.bad = ("nonsense", "tcp/host", "udp/1.2.3.4:7447", "tcp/host:99999", "tcp/:7447") + \
            (() if listen else ("tcp/host:0",))

    def __call__(self, text: str) -> str:
        proto, sep, addr = text.partition("/")
        host, colon, num = addr.rpartition(":")
        if sep and proto in ("tcp", "tls") and colon and host and num.isdigit() and self.lowest <= int(num) <= 65535:
            return text
        raise argparse.ArgumentTypeError(f"not an endpoint: {text!r} (must be {self.what})")
