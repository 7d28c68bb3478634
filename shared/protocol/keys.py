"""Every Zenoh key expression of beamlock is built and parsed here.

Nothing else in the code base writes a key as a literal string.  The layout:

    beamlock/<site>/<service>/cmd/<verb>/by/<login>
                                              requests that change things (queryables), named by
                                              the sender's login: a secured router lets a login send
                                              only its own (services/router_acl.py), so the server
                                              knows who commands (the mount's session owner)
    beamlock/<site>/<service>/query/<name>    requests that only read (queryables)
    beamlock/<site>/<service>/tm/<topic>      telemetry (published)
    beamlock/<site>/<service>/state           the service's current state (queryable)
    beamlock/<site>/<service>/hw/<dev>/<verb> simulated hardware links (sim only)
    beamlock/<site>/<service>/at/<instance>/<name>  requests to one instance of a service that runs
                                              many (the training workers: run, cancel, state)
    beamlock/<site>/alive/<service>/<instance> liveliness tokens

`docs/PROTOCOL.md` lists every key with its publisher, listeners, schema and
rate.
"""

from __future__ import annotations

import functools

import re
from dataclasses import dataclass

ROOT = "beamlock"
SERVICES = ("mount", "sdr", "ephemeris", "agent", "sim", "trainer", "worker", "study", "viewer", "cli")
KINDS = ("cmd", "query", "tm", "state", "hw", "at")
BY = "by"  # a command's key ends in by/<login>: who sends it

_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")


class KeyError_(ValueError):
    """A key expression that does not follow the beamlock layout."""


def _check_chunk(what: str, value: str) -> str:
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise KeyError_(f"{what} {value!r} must be a non-empty word of letters, digits, '_', '.', '-'")
    return value


def _check_service(service: str) -> str:
    if service not in SERVICES:
        raise KeyError_(f"unknown service {service!r}; known: {', '.join(SERVICES)}")
    return service


@dataclass(frozen=True)
class KeyParts:
    site: str
    service: str
    kind: str  # one of KINDS, or "alive"
    name: str  # verb, topic or query name; "" for state; "<dev>/<verb>" for hw; "<instance>/<name>" for at;
    # instance for alive
    by: str = ""  # a command's sender's login (the key's by/<login>); "" for every other kind


@dataclass(frozen=True)
class Keys:
    """Key builder for one site."""

    site: str

    def __post_init__(self) -> None:
        _check_chunk("site", self.site)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.site}"

    def _svc(self, service: str) -> str:
        return f"{self.prefix}/{_check_service(service)}"

    def cmd(self, service: str, verb: str, by: str | None = None) -> str:
        """A command's key; with `by`, as sent by that login (the bus adds its own: Bus.sign)."""
        key = f"{self._svc(service)}/cmd/{_check_chunk('verb', verb)}"
        return key if by is None else signed(key, by)

    def cmd_all(self, service: str) -> str:
        """Wildcard a service declares its command queryable on (unknown verbs get a clear reply):
        every verb, signed by any login (and unsigned, to refuse it with a reason)."""
        return f"{self._svc(service)}/cmd/**"

    def query(self, service: str, name: str) -> str:
        return f"{self._svc(service)}/query/{_check_chunk('query', name)}"

    def query_all(self, service: str) -> str:
        return f"{self._svc(service)}/query/*"

    def tm(self, service: str, topic: str) -> str:
        return f"{self._svc(service)}/tm/{_check_chunk('topic', topic)}"

    def state(self, service: str) -> str:
        return f"{self._svc(service)}/state"

    def state_all(self) -> str:
        """Every service's state queryable on this site (one reply each)."""
        return f"{self.prefix}/*/state"

    def hw(self, device: str, verb: str) -> str:
        """A simulated hardware link served by sim_svc (the mount's and SDR's `sim` drivers)."""
        return f"{self._svc('sim')}/hw/{_check_chunk('device', device)}/{_check_chunk('verb', verb)}"

    def hw_all(self) -> str:
        return f"{self._svc('sim')}/hw/**"

    def at(self, service: str, instance: str, name: str) -> str:
        """A request to one instance of a service that runs many (a training worker)."""
        return f"{self._svc(service)}/at/{_check_chunk('instance', instance)}/{_check_chunk('name', name)}"

    def at_all(self, service: str, name: str) -> str:
        """The same request to every instance (one answer each: `beamlock workers`)."""
        return f"{self._svc(service)}/at/*/{_check_chunk('name', name)}"

    def alive(self, service: str, instance: str) -> str:
        return f"{self.prefix}/alive/{_check_service(service)}/{_check_chunk('instance', instance)}"

    def alive_of(self, service: str) -> str:
        """Every instance's token of one service (the training workers the job board watches)."""
        return f"{self.prefix}/alive/{_check_service(service)}/*"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def everything(self) -> str:
        return f"{self.prefix}/**"


def is_command(key: str) -> bool:
    """Whether a key (or a pattern such as .../cmd/**) is a command's: beamlock/<site>/<service>/cmd/..."""
    segs = str(key).split("/")
    return len(segs) > 4 and segs[3] == "cmd"


def signed(key: str, login: str) -> str:
    """A command key as sent by `login` (key/by/<login>)."""
    return f"{key}/{BY}/{_check_chunk('login', login)}"


def as_sent(key: str, login: str) -> str:
    """Any key as `login` sends it: a command not yet signed, signed by it; every other key as it is."""
    return signed(key, login) if is_command(key) and f"/{BY}/" not in key else key


def command_queryable(key: str) -> str:
    """What a queryable for a command key is declared on: the key with any signature after it
    (`**` also holds the unsigned key, which the server refuses naming the form)."""
    return key if key.endswith("/**") else f"{key.removesuffix('/*')}/**"


def all_sites() -> str:
    return f"{ROOT}/**"


def alive_everywhere() -> str:
    return f"{ROOT}/*/alive/**"


def parse(key: str) -> KeyParts:
    """Split a concrete key into its parts; raises KeyError_ naming what is wrong."""
    return _parse(str(key))


@functools.lru_cache(maxsize=1024)  # every request parses its key, and a service sees few: bounded, errors not kept
def _parse(key: str) -> KeyParts:
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise KeyError_(f"not a beamlock key: {key!r}")
    site = _check_chunk("site", parts[1])
    if parts[2] == "alive":
        if len(parts) != 5:
            raise KeyError_(f"liveliness key must be {ROOT}/<site>/alive/<service>/<instance>: {key!r}")
        return KeyParts(site, _check_service(parts[3]), "alive", _check_chunk("instance", parts[4]))
    service = _check_service(parts[2])
    kind = parts[3]
    rest = parts[4:]
    if kind == "state":
        if rest:
            raise KeyError_(f"state key takes no suffix: {key!r}")
        return KeyParts(site, service, kind, "")
    if kind == "hw":
        if len(rest) != 2:
            raise KeyError_(f"hw key must be .../hw/<device>/<verb>: {key!r}")
        return KeyParts(site, service, kind, "/".join(_check_chunk("hw", r) for r in rest))
    if kind == "at":
        if len(rest) != 2:
            raise KeyError_(f"at key must be .../at/<instance>/<name>: {key!r}")
        return KeyParts(site, service, kind, "/".join(_check_chunk("at", r) for r in rest))
    if kind == "cmd" and len(rest) == 3 and rest[1] == BY:
        return KeyParts(site, service, kind, _check_chunk(kind, rest[0]), _check_chunk("login", rest[2]))
    if kind in ("cmd", "query", "tm"):
        if len(rest) != 1:
            raise KeyError_(f"{kind} key must end in exactly one name"
                            + (f" (and {BY}/<login>)" if kind == "cmd" else "") + f": {key!r}")
        return KeyParts(site, service, kind, _check_chunk(kind, rest[0]))
    raise KeyError_(f"unknown key kind {kind!r} in {key!r}; known: {', '.join(KINDS)}")


def intersects(a: str, b: str) -> bool:
    """Whether two key expressions share a key: `*` is one chunk, `**` any number (Zenoh's rules,
    without `$*`).  The in-memory bus routes with this as Zenoh's router does."""
    return _intersects(tuple(str(a).split("/")), tuple(str(b).split("/")))


def _intersects(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        rest = a or b
        return all(c == "**" for c in rest)
    if a[0] == "**":
        return _intersects(a[1:], b) or _intersects(a, b[1:])
    if b[0] == "**":
        return _intersects(a, b[1:]) or _intersects(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _intersects(a[1:], b[1:])
    return False
