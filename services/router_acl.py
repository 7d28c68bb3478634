"""The secured routers' configurations, generated from the subject registry (shared/protocol/subjects.py).

deploy/router-secure.json5 (login, plain TCP), deploy/router-tls.json5 (TLS) and
deploy/router-mtls.json5 (mutual TLS) are written by this module: one `access_control`
block, built from :data:`shared.protocol.subjects.SUBJECTS`, and each file's own listen endpoint and
TLS settings.  Edit this module, not the files, then:

    python -m services.router_acl                # print the access_control block (JSON)
    python -m services.router_acl --write        # rewrite the three files in deploy/
    python -m services.router_acl --check        # exit 1 if one differs from what the registry gives

What the registry gives:

- one login per service process, named as the service (``mount``, ``sdr``, ``agent``, ...): the
  owner's side of every subject, so each serves its own requests (on `declared_on` where the
  queryable is declared on a wildcard; a command's with any ``by/<login>`` after it), publishes its
  own telemetry and declares its own liveliness token, and nothing of another service's;
- everyone's reads: the telemetry, state queries and liveliness of the registry (every role
  has them, the observer nothing else);
- the operator: every request of the registry (a command only signed ``by/operator``) and every
  other message on ``beamlock/**``.

A command's key ends in ``by/<login>`` (shared/protocol/keys.py), and a login may send a command
signed only with its own name: so the server of a command knows, vouched for by the router, which
login sent it (the mount's tracking session belongs to its commander's login, and an operator
cannot pass for the agent).

What the registry does not say (its `used_by` is prose): which requests a service sends.  That
is :data:`ASKS`, the policy, with every key checked against the registry.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from services.zenoh_conf import MAX_MESSAGE_BYTES
from shared.protocol import keys as keymod
from shared.protocol.subjects import PLACEHOLDERS, SERVICE_PROCESSES, SUBJECTS, Subject

# One login per service process (named as the service), the operator and the observer.
SERVICE_ROLES = SERVICE_PROCESSES
ROLES = ("operator", *SERVICE_ROLES, "observer")
ANY_SITE = f"{keymod.ROOT}/*"
COMMAND = "python -m services.router_acl --write"
DICTIONARY_PATH = "/etc/zenoh/beamlock/passwords"  # where the configurations read it (compose mounts it there)
DEPLOY = Path(__file__).resolve().parent.parent / "deploy"

# The requests each service's login sends, besides everyone's reads (state, liveliness); the operator may send
# every request.  Keys as in shared/protocol/subjects.py; the owner of each serves it.  A login not here sends none.
ASKS: dict[str, tuple[str, ...]] = {
    # the scan/track loop, the session's preparation and recording, the registry's models
    "agent": ("mount/cmd/goto", "mount/cmd/stop", "mount/cmd/stow", "mount/cmd/heartbeat",
              "sdr/cmd/dwell", "sdr/cmd/reset", "sdr/cmd/record", "sdr/cmd/record_stop",
              "ephemeris/query/position", "sim/cmd/load", "sim/query/truth",
              "trainer/query/models", "trainer/query/model", "trainer/query/jobs"),
    # the `sim` drivers: each its own hardware, and nobody else's (only the sim and the mount move the dish)
    "mount": ("sim/hw/mount/goto", "sim/hw/mount/stop", "sim/hw/mount/home", "sim/hw/mount/read"),
    "sdr": ("sim/hw/sdr/iq",),
    # the viewer's predicted track (its buttons need an operator's login: docs/SECURITY.md)
    "viewer": ("ephemeris/query/position",),
    # the job board handing jobs to its workers; a worker's reports to the board (not a job's submission)
    "trainer": ("worker/at/<instance>/run", "worker/at/<instance>/cancel", "worker/at/<instance>/state"),
    "worker": ("trainer/cmd/checkpoint", "trainer/cmd/job_end"),
}

# Telemetry a service's login publishes besides its own keys: a worker publishes its jobs' progress under
# `trainer`, where the board and the viewer listen (docs/PROTOCOL.md).  Keys as in shared/protocol/subjects.py.
ALSO_PUBLISHES: dict[str, tuple[str, ...]] = {"worker": ("trainer/tm/progress",)}

# Everyone's reads, after beamlock/*/: patterns wide enough for a subscription or get on a wildcard
# (`beamlock echo` on */tm/*, `beamlock status` on */state, a watcher on alive/**).
TELEMETRY_READ = "*/tm/*"
ALIVE_READ = "alive/**"
ALL_STATES = "*/state"  # the `<service>/state` get of `beamlock status`: the servers' query egress needs it

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


class AclError(ValueError):
    """A registry or policy the access control cannot be built from."""


def _owners(s: Subject) -> tuple[str, ...]:
    """The services that own a subject (each service for a `<service>` key)."""
    if s.service in PLACEHOLDERS:
        return PLACEHOLDERS[s.service] or ()
    return (s.service,)


def _pattern(key: str, service: str = "") -> str:
    """A key after beamlock/*/ with its placeholders filled: `<service>` with `service`, the others `*`."""
    segs = [(service or "*") if seg == "<service>" else "*" if seg in PLACEHOLDERS else seg for seg in key.split("/")]
    return "/".join(segs)


def _serve_pattern(s: Subject, service: str) -> str:
    """Where the owner declares a subject's queryable: a command's with any by/<login> after it."""
    p = _pattern(s.declared_on or s.key, service)
    return keymod.command_queryable(p) if s.kind == "cmd" else p


def _ask_pattern(s: Subject, login: str) -> str:
    """A request as `login` sends it: a command signed by/<login>."""
    p = _pattern(s.key)
    return keymod.signed(p, login) if s.kind == "cmd" else p


def _full(patterns) -> list[str]:
    return [f"{keymod.ROOT}/**" if p == "**" else f"{ANY_SITE}/{p}" for p in dict.fromkeys(patterns)]


def _subject(key: str, subjects: tuple[Subject, ...], table: str = "ASKS") -> Subject:
    for s in subjects:
        if s.key == key:
            return s
    raise AclError(f"{table} names {key!r}, which shared/protocol/subjects.py does not declare")


@dataclass(frozen=True)
class Role:
    """What one service login does: the keys it serves, publishes, asks and holds tokens on (after beamlock/*/)."""

    name: str
    serves: tuple[str, ...]
    publishes: tuple[str, ...]
    asks: tuple[str, ...]
    tokens: tuple[str, ...]
    services: tuple[str, ...]  # the processes that run with it


def service_roles(subjects: tuple[Subject, ...] = SUBJECTS) -> dict[str, Role]:
    """Each service login's keys, from the registry (owners) and ASKS (requests it sends)."""
    out = {}
    unknown = set(ASKS) - set(SERVICE_ROLES)
    if unknown:
        raise AclError(f"ASKS names {', '.join(sorted(unknown))}, not a service process")
    for role in SERVICE_ROLES:
        serves, publishes, tokens = [], [], []
        for s in subjects:
            for svc in _owners(s):
                if svc != role:  # each service process's login is its own name
                    continue
                if s.is_request:
                    serves.append(_serve_pattern(s, svc))
                elif s.direction == "telemetry":
                    publishes.append(_pattern(s.key, svc))
                else:
                    tokens.append(_pattern(s.key, svc))
        for key in ALSO_PUBLISHES.get(role, ()):
            s = _subject(key, subjects, "ALSO_PUBLISHES")
            if s.direction != "telemetry":
                raise AclError(f"ALSO_PUBLISHES[{role!r}] names {key!r}, which is {s.direction}, not telemetry")
            publishes.append(_pattern(s.key))
        asks = []
        for key in ASKS.get(role, ()):
            s = _subject(key, subjects)
            if not s.is_request:
                raise AclError(f"ASKS[{role!r}] names {key!r}, which is {s.direction}, not a request")
            asks.append(_ask_pattern(s, role))
        out[role] = Role(role, *(tuple(dict.fromkeys(x)) for x in (serves, publishes, asks, tokens)), (role,))
    return out


def operator_asks(subjects: tuple[Subject, ...] = SUBJECTS) -> list[str]:
    """Every request of the registry as the operator sends it (commands by/operator), and every
    service's state at once (`beamlock status`)."""
    return list(dict.fromkeys([ALL_STATES] + [_ask_pattern(s, "operator") for s in subjects if s.is_request]))


@functools.lru_cache(maxsize=None)
def _sendable(login: str) -> tuple[str, ...] | None:
    if login not in ROLES:
        return None
    asks = operator_asks() if login == "operator" else service_roles()[login].asks if login in SERVICE_ROLES else ()
    return tuple(_full([*asks, *_reads(SUBJECTS)[1]]))


def may_ask(login: str, key: str) -> bool | None:
    """Whether the secured routers let `login` send a request on `key` (a whole key; a command as
    `login` signs it): what a caller that got no answer tells its user.  None for a login none of
    ROLES is (a router without logins, where a process's login is its service's name)."""
    patterns = _sendable(login)
    if patterns is None:
        return None
    key = keymod.as_sent(key, login)
    return any(keymod.intersects(p, key) for p in patterns)


def logins_that_may_ask(key: str) -> list[str]:
    """The ROLES the secured routers let send a request on `key` (unsigned)."""
    return [r for r in ROLES if may_ask(r, key)]


def _reads(subjects: tuple[Subject, ...]) -> tuple[list[str], list[str], list[str]]:
    """Everyone's telemetry, state and liveliness patterns, checked to hold every such key of the registry."""
    states = []
    for s in subjects:
        if s.direction == "telemetry":
            wide = TELEMETRY_READ
        elif s.direction == "liveliness":
            wide = ALIVE_READ
        elif s.direction == "query" and s.segments[-1] == "state":
            states.append(ALL_STATES if s.service in PLACEHOLDERS else _pattern(s.key))
            continue
        else:
            continue
        for ex in s.examples():  # concrete keys: inside the pattern when they meet it
            if not keymod.intersects(f"{ANY_SITE}/{wide}", ex):
                raise AclError(f"{s.key}: {ex} is not under {ANY_SITE}/{wide}: add a read rule for it")
    return [TELEMETRY_READ], sorted(set(states), key=lambda p: p != ALL_STATES), [ALIVE_READ]


def _rule(rid: str, flows: list[str], messages: list[str], patterns) -> dict:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": _full(patterns)}


def access_control(subjects: tuple[Subject, ...] = SUBJECTS) -> dict:
    """The `access_control` block of the secured routers (zenoh 1.10), as zenoh reads it back."""
    telemetry, states, alive = _reads(subjects)
    rules = [
        _rule("read-telemetry-in", ["ingress"], ["declare_subscriber"], telemetry),
        _rule("read-telemetry-out", ["egress"], ["put", "delete"], telemetry),
        _rule("read-state-in", ["ingress"], ["query"], states),
        _rule("read-state-out", ["egress"], ["reply"], states),
        _rule("watch-alive-in", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], alive),
        _rule("watch-alive-out", ["egress"], ["liveliness_token"], alive),
        # Who listens or serves what (no data): a publisher needs to know of the subscribers, or its session
        # drops what it publishes.
        _rule("declarations-out", ["egress"], ["declare_subscriber", "declare_queryable",
                                               "declare_liveliness_subscriber"], ["**"]),
    ]
    policies = [{"id": "everyone-reads", "subjects": list(ROLES), "rules": [r["id"] for r in rules]}]
    for role in service_roles(subjects).values():
        n = role.name
        mine = []
        if role.serves:
            # A service's own state (`<service>/state`): the query egress of `beamlock/<site>/*/state` covers it.
            own_states = [p for p in role.serves if p.count("/") == 1 and p.endswith("/state")]
            out = [p for p in role.serves if p not in own_states] + ([ALL_STATES] if own_states else [])
            mine += [_rule(f"{n}-serve-in", ["ingress"], ["declare_queryable", "reply"], role.serves),
                     _rule(f"{n}-serve-out", ["egress"], ["query"], out)]
        if role.publishes:
            mine.append(_rule(f"{n}-publish", ["ingress"], ["put"], role.publishes))
        if role.asks:
            mine += [_rule(f"{n}-ask-in", ["ingress"], ["query"], role.asks),
                     _rule(f"{n}-ask-out", ["egress"], ["reply"], role.asks)]
        if role.tokens:
            mine.append(_rule(f"{n}-alive", ["ingress"], ["liveliness_token"], role.tokens))
        rules += mine
        policies.append({"id": n, "subjects": [n], "rules": [r["id"] for r in mine]})
    # The operator: every request, a command only signed as itself (so it cannot pass for the agent
    # that owns the mount's session), and every other message anywhere.
    op = [_rule("operator-ask", ["ingress"], ["query"], operator_asks(subjects)),
          _rule("operator-in", ["ingress"], [m for m in ALL_MESSAGES if m != "query"], ["**"]),
          _rule("operator-out", ["egress"], list(ALL_MESSAGES), ["**"])]
    rules += op
    policies.append({"id": "operator", "subjects": ["operator"], "rules": [r["id"] for r in op]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": r, "usernames": [r]} for r in ROLES], "policies": policies}


# --- the files -----------------------------------------------------------------------------------

WIDTH = 110


def _items(values, indent: str, first: str) -> list[str]:
    """`first` followed by a JSON list, wrapped at WIDTH with continuation lines under its first item."""
    lines, line = [], indent + first + "["
    pad = " " * len(line)
    for i, v in enumerate(values):
        item = json.dumps(v) + ("," if i < len(values) - 1 else "]")
        if len(line) + len(item) + 1 > WIDTH and not line.endswith("["):
            lines.append(line.rstrip())
            line = pad
        line += item + " "
    return lines + [line.rstrip()]


def _rule_text(r: dict) -> list[str]:
    ind = " " * 6
    head = f'{{ id: {json.dumps(r["id"])}, permission: "allow", flows: {json.dumps(r["flows"])},'
    messages = f' messages: {json.dumps(r["messages"])},'
    if len(ind + head + messages) <= WIDTH:
        lines = [ind + head + messages]
    else:
        lines = [ind + head] + _items(r["messages"], ind + "  ", "messages: ")
        lines[-1] += ","
    lines += _items(r["key_exprs"], ind + "  ", "key_exprs: ")
    lines[-1] += " },"
    return lines


def _comment(text: str, indent: str = "") -> list[str]:
    return [(indent + "// " + line).rstrip() for line in text.strip("\n").split("\n")]


def _role_summary(roles: dict[str, Role]) -> str:
    def keys(ps) -> str:
        return ", ".join(ps) if ps else "nothing"
    out = ["Roles (the `subjects` below), one per service process and its user name the service's, so each",
           "serves, publishes and declares only its own keys.  A command's key ends in by/<login> and a",
           "login sends only its own: the mount knows which login commands it, vouched for by the router.",
           "More user names in a subject's `usernames` get the same role, but a command only signed with",
           "the role's own name.  Keys after beamlock/*/:",
           "  operator  every request (a command signed by/operator) and every other message on beamlock/**",
           "            (the CLI: track, echo, bench, train --connect; the viewer when its buttons must work)"]
    for r in roles.values():
        out.append(f"  {r.name:<9} the {', '.join(r.services)} process{'es' if len(r.services) > 1 else ''}:")
        for what, ps in (("serves", r.serves), ("publishes", r.publishes), ("asks", r.asks),
                         ("tokens", r.tokens)):
            words = f"{what} {keys(ps)}".split(" ")
            line = " " * 12
            for w in words:
                if len(line) + len(w) + 1 > WIDTH - 3 and line.strip():
                    out.append(line.rstrip())
                    line = " " * 14
                line += w + " "
            out.append(line.rstrip())
    out += ["  observer  read only: subscribes to */tm/* (exact keys or that pattern; not beamlock/**), asks",
            "            */state and worker/at/*/state, watches alive/**",
            "Every role has the observer's reads."]
    return "\n".join(out)


HOW_ACL_WORKS = """
Every session must log in with a user of the dictionary file below, or
open() fails on the client.  What a user may send or receive then depends on
its role; anything no rule allows is dropped by the router without an error to
the sender (a denied put vanishes, a denied get gets no reply at all).

{roles}

Rules only allow (default_permission is "deny"): zenoh 1.10 let an allow win
over a deny that matched the same message, so nothing here builds on
precedence.  A message's key expression must be INCLUDED in a rule's: a
subscription on beamlock/site/** is not included in beamlock/*/*/tm/* and is
denied, whatever it would have matched.

Ingress = from that client into the router; egress = from the router to it.
Checked on this machine (tests/test_secure_e2e.py):
  put/sub:     publisher `put` ingress; subscriber `declare_subscriber` ingress
               and `put` egress; AND `declare_subscriber` egress to the
               publisher (without it the publisher's session thinks nobody
               listens and drops every sample before it leaves)
  get/reply:   querier `query` ingress and `reply` egress; queryable
               `declare_queryable` ingress, `query` egress, `reply` ingress
  liveliness:  token holder `liveliness_token` ingress; watcher
               `declare_liveliness_subscriber` ingress and `liveliness_token`
               egress (a token's end travels the same way)
"""

DICTIONARY = """
Lines `user:password` (the password is everything after the first
':'); no comments, blank lines are fine.  A session that is not in it
cannot open.  compose mounts $BEAMLOCK_SECRETS/passwords here
(deploy/compose.secure.yaml).  The shipped deploy/secrets.example
has example passwords that everybody knows: a deployment MUST
make its own (`python -m beamlock.passwords --out DIR`).
"""

LIMITS = """
No shared memory between processes on one host: zenoh 1.10 keeps every
sender's 16 MiB pool mapped for good, so each client session that sent large
messages cost the router and its peers 16 MiB more (docs/SECURITY.md section
10).  No message over the largest payload beamlock sends (16 MiB, and 1 MiB
of headroom); each key's own limit is the services' (shared/protocol/subjects.py).
"""

CERTS = """
Certificates: `python -m beamlock.certs --out DIR --dns router --ip 127.0.0.1`
makes a test CA (ca.pem), the router's leaf (router.pem, router-key.pem) and a
client leaf (client.pem, client-key.pem).  The router's certificate must be a
leaf (basicConstraints CA:FALSE: rustls refuses a CA used as an end entity)
whose subjectAltName has every name or address clients connect to
(tls/router:7447 needs DNS:router).  compose mounts $BEAMLOCK_CERTS at
/etc/zenoh/beamlock/certs (deploy/compose.secure.yaml).
"""


@dataclass(frozen=True)
class RouterFile:
    """One secured router's configuration: what is its own, around the shared access control."""

    name: str  # deploy/<name>.json5
    title: str  # the comment at the top, after the line saying the file is generated
    tls: bool = False
    mtls: bool = False

    @property
    def path(self) -> Path:
        return DEPLOY / f"{self.name}.json5"


FILES = (
    RouterFile("router-secure", """
beamlock's Zenoh router with user/password login and access control
(zenohd 1.10.2, or `python -m services.router --zenoh-config deploy/router-secure.json5`).
Plain TCP: the password itself does not cross the link (zenoh's login is a
challenge-response on a nonce of the router's), but the user name, every
command and all telemetry do, unencrypted, and nothing protects a session
after its login; an eavesdropper can also try passwords offline against a
captured handshake.  Use deploy/router-tls.json5 on any network you do not
own end to end.  docs/SECURITY.md explains the roles, the files and the limits.
"""),
    RouterFile("router-tls", """
beamlock's Zenoh router over TLS, with user/password login and access control
(zenohd 1.10.2, or `python -m services.router --zenoh-config deploy/router-tls.json5`).
The same roles and rules as deploy/router-secure.json5 (the same generated
access_control); docs/SECURITY.md explains them.  Here the link is TLS: clients
check the router's certificate against their root CA (BEAMLOCK_TLS_ROOT_CA), and
the passwords travel encrypted.

Mutual TLS (the router also checks each client's certificate) is
deploy/router-mtls.json5: this file with `enable_mtls: true` and the CA that
signs the clients' certificates as `root_ca_certificate`.  Clients then need
BEAMLOCK_TLS_CERT and BEAMLOCK_TLS_KEY too.
""", tls=True),
    RouterFile("router-mtls", """
beamlock's Zenoh router over mutual TLS, with user/password login and access
control (zenohd 1.10.2, or `python -m services.router --zenoh-config deploy/router-mtls.json5`).
deploy/router-tls.json5 with one switch: `enable_mtls: true`.  The router
then refuses any client whose certificate the root CA below did not sign (a
client without a certificate cannot open a session), and the login and the
access control of deploy/router-secure.json5 apply on top: the certificate
says which machine, the user name which role (docs/SECURITY.md).

Clients: BEAMLOCK_TLS_ROOT_CA (the CA of the router's certificate) and
BEAMLOCK_TLS_CERT / BEAMLOCK_TLS_KEY (their own leaf, extendedKeyUsage
clientAuth: `python -m beamlock.certs` writes client.pem and client-key.pem).
""", tls=True, mtls=True),
)


def _acl_text(ac: dict) -> list[str]:
    lines = ["  access_control: {", "    enabled: true,", '    default_permission: "deny",', "    rules: ["]
    for r in ac["rules"]:
        lines += _rule_text(r)
    lines += ["    ],", "    subjects: ["]
    lines += [f'      {{ id: {json.dumps(s["id"])}, usernames: {json.dumps(s["usernames"])} }},'
              for s in ac["subjects"]]
    lines += ["    ],", "    policies: ["]
    for p in ac["policies"]:
        lines.append(f'      {{ id: {json.dumps(p["id"])}, subjects: {json.dumps(p["subjects"])},')
        lines += _items(p["rules"], " " * 8, "rules: ")
        lines[-1] += " },"
    return lines + ["    ],", "  },"]


def render(f: RouterFile, subjects: tuple[Subject, ...] = SUBJECTS) -> str:
    """The whole text of one secured router's configuration."""
    ac = access_control(subjects)
    head = (f"GENERATED by `{COMMAND}` (services/router_acl.py) from the subject\n"
            "registry, shared/protocol/subjects.py: do not edit by hand; `python -m services.router_acl --check`\n"
            "(tests/test_compose.py) fails when this file differs from what the registry gives.\n")
    lines = _comment(head) + ["//"] + _comment(f.title)
    if f.tls:
        lines += ["//"] + _comment(CERTS)
    else:
        lines += ["//"] + _comment(HOW_ACL_WORKS.format(roles=_role_summary(service_roles(subjects))))
    endpoint = "tls/[::]:7447" if f.tls else "tcp/[::]:7447"
    lines += ["{", '  mode: "router",', "  listen: {"]
    lines += ["    // TLS only, on every interface of the container."] if f.tls else []
    lines += [f"    endpoints: [{json.dumps(endpoint)}],", "  },",
              "  scouting: {", "    multicast: { enabled: false },", "  },", "  transport: {"]
    lines += _comment(LIMITS, " " * 4)
    lines += ["    shared_memory: { enabled: false },", "    link: {",
              f"      rx: {{ max_message_size: {MAX_MESSAGE_BYTES} }},"]
    if f.tls:
        ca = "(mutual TLS)." if f.mtls else ": used only with enable_mtls."
        lines += ["      tls: {",
                  '        listen_certificate: "/etc/zenoh/beamlock/certs/router.pem",',
                  '        listen_private_key: "/etc/zenoh/beamlock/certs/router-key.pem",',
                  f"        // The CA that signs the clients' certificates{' ' if f.mtls else ''}{ca}",
                  '        root_ca_certificate: "/etc/zenoh/beamlock/certs/ca.pem",',
                  f"        enable_mtls: {'true' if f.mtls else 'false'},", "      },"]
    lines += ["    },"]
    lines += ["    auth: {", "      usrpwd: {"]
    lines += _comment(DICTIONARY if not f.tls else
                      "As in deploy/router-secure.json5: lines `user:password`, no comments.\n"
                      "deploy/secrets.example/passwords is an example everybody knows: a\n"
                      "deployment MUST make its own (python -m beamlock.passwords).", " " * 8)
    lines += [f'        dictionary_file: {json.dumps(DICTIONARY_PATH)},', "      },", "    },", "  },"]
    if f.tls:
        lines.append("  // --- the access control of deploy/router-secure.json5 (generated: the three are equal) ---")
    lines += _acl_text(ac) + ["}"]
    return "\n".join(lines) + "\n"


# --- the example logins -----------------------------------------------------------------------

DICTIONARY_FILE = "passwords"  # the router's user:password file in a secrets directory


def local_router_config(secrets_dir: Path) -> str:
    """deploy/router-secure.json5 reading its dictionary from `secrets_dir` (`beamlock up --secure`,
    which gives its own --listen)."""
    text = render(FILES[0])
    return text.replace(json.dumps(DICTIONARY_PATH), json.dumps(str(Path(secrets_dir) / DICTIONARY_FILE)))
SECRETS_EXAMPLE = DEPLOY / "secrets.example"


def secret_files(passwords: dict[str, str]) -> dict[str, str]:
    """File name -> text of a secrets directory (beamlock.passwords makes one): the router's dictionary
    and each login's password file."""
    out = {DICTIONARY_FILE: "".join(f"{login}:{pw}\n" for login, pw in passwords.items())}
    out.update({f"{login}.password": pw + "\n" for login, pw in passwords.items()})
    return out


def make_passwords(out: Path, logins: tuple[str, ...] = ROLES, force: bool = False) -> dict[str, str]:
    """Write a secrets directory with random passwords; returns login -> password.  Refuses (and
    writes nothing) when a file is there already and not `force`."""
    passwords = {login: secrets.token_urlsafe(24) for login in logins}
    texts = secret_files(passwords)
    out = Path(out)
    there = [name for name in texts if (out / name).exists()]
    if there and not force:
        raise FileExistsError(f"{out}: {', '.join(there)} already there (give --force to replace them)")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    for name, text in texts.items():
        path = out / name
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(path, 0o600)  # an existing file (--force) keeps its mode otherwise
    return passwords


def example_secrets() -> dict[Path, str]:
    """deploy/secrets.example: every role's login with a password everybody knows (the compose default)."""
    texts = secret_files({r: f"example-{r}-password-change-me" for r in ROLES})
    return {SECRETS_EXAMPLE / name: text for name, text in texts.items()}


def _texts(files=FILES) -> dict[Path, str]:
    return {f.path: render(f) for f in files} | example_secrets()


def stale(files=FILES) -> list[Path]:
    """The files whose text differs from what the registry gives (or that are missing)."""
    return [p for p, text in _texts(files).items() if not p.is_file() or p.read_text(encoding="utf-8") != text]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.router_acl",
                                 description="Generate the secured routers' configurations (deploy/router-secure, "
                                             "router-tls, router-mtls .json5) from the subject registry.")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the files in deploy/ that are out of date")
    mode.add_argument("--check", action="store_true", help="exit 1 if a file is out of date")
    args = ap.parse_args(argv)
    try:
        if not (args.write or args.check):
            json.dump(access_control(), sys.stdout, indent=2)
            sys.stdout.write("\n")
            return 0
        old = stale()
    except AclError as exc:
        print(f"router_acl: {exc}", file=sys.stderr)
        return 2
    if args.check:
        for p in old:
            print(f"{p}: out of date with shared/protocol/subjects.py; run `{COMMAND}`", file=sys.stderr)
        return 1 if old else 0
    for path, text in _texts().items():
        if path in old:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
            print(f"{path}: rewritten", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
