"""One helper turns flags, environment and an optional file into a zenoh.Config.

Without a file: client mode, connecting to tcp/127.0.0.1:7447, multicast
scouting off (deployments use a router and explicit endpoints: multicast does
not cross container networks), a 2 s lease.  --mode / --connect / --listen (or
BEAMLOCK_MODE / BEAMLOCK_CONNECT / BEAMLOCK_LISTEN, comma-separated endpoints)
change that.  With a JSON5 file (--zenoh-config or BEAMLOCK_ZENOH_CONFIG) the
file is the base and stands as written, except for what those flags or
variables say explicitly.

Credentials and TLS, for a router with login and access control
(deploy/router-secure.json5, deploy/router-tls.json5; docs/SECURITY.md), go
over the file or the defaults alike:

    --user NAME            or $BEAMLOCK_USER           transport/auth/usrpwd/user
    --password-file FILE   or $BEAMLOCK_PASSWORD_FILE  transport/auth/usrpwd/password (the file's first line)
                           or $BEAMLOCK_PASSWORD       (a bare variable: only when no file is named)
    --tls-root-ca FILE     or $BEAMLOCK_TLS_ROOT_CA    transport/link/tls/root_ca_certificate
    --tls-cert FILE        or $BEAMLOCK_TLS_CERT       transport/link/tls/connect_certificate  } mutual TLS:
    --tls-key FILE         or $BEAMLOCK_TLS_KEY        transport/link/tls/connect_private_key  } enable_mtls

A password is only read when there is a user: without one, a password file
named in the environment is ignored (compose.yaml always names one), and
--password-file alone is an error.  Give a user only to a router that asks for
logins: zenoh 1.10.2 refuses a session that offers one to a router without.
The password never appears in an error, a log line or the repr of the settings.
open_error_reason() says in one line why a session did not open (zenoh's own
message is the same for no router, a refused login and a failed TLS handshake).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
from pathlib import Path

from services.flags import endpoint
from shared.protocol.schema import MAX_PAYLOAD_BYTES

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# The largest message a session or router takes (transport/link/rx/max_message_size): beamlock's largest
# payload and headroom for zenoh's own framing.  A bigger one is dropped by the receiver (a query then
# gets one error reply, `Timeout`, once its timeout has passed; a put vanishes).
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 1024 * 1024


class _Secret(str):
    """A password: the value itself for zenoh (json.dumps), hidden from repr (printed settings, logs)."""

    def __repr__(self) -> str:
        return "'<hidden>'"


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("client", "peer", "router"), default=None,
                   help="zenoh session mode (default client, or $BEAMLOCK_MODE)")
    g.add_argument("--connect", "-e", action="append", default=None, metavar="ENDPOINT", type=endpoint(),
                   help=f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT}, or $BEAMLOCK_CONNECT)")
    g.add_argument("--listen", "-l", action="append", default=None, metavar="ENDPOINT", type=endpoint(listen=True),
                   help="endpoint to listen on, repeatable (or $BEAMLOCK_LISTEN)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a zenoh JSON5 config file (or $BEAMLOCK_ZENOH_CONFIG)")
    g.add_argument("--user", default=None, metavar="NAME",
                   help="user name to log in to the router with (or $BEAMLOCK_USER)")
    g.add_argument("--password-file", default=None, metavar="FILE",
                   help="file whose first line is the password (or $BEAMLOCK_PASSWORD_FILE, or else $BEAMLOCK_PASSWORD)")
    g.add_argument("--tls-root-ca", default=None, metavar="PEM",
                   help="CA certificate that signed the router's, for tls/ endpoints (or $BEAMLOCK_TLS_ROOT_CA)")
    g.add_argument("--tls-cert", default=None, metavar="PEM",
                   help="client certificate for mutual TLS (or $BEAMLOCK_TLS_CERT; needs --tls-key)")
    g.add_argument("--tls-key", default=None, metavar="PEM",
                   help="the client certificate's private key (or $BEAMLOCK_TLS_KEY)")


def _env_list(name: str) -> list[str] | None:
    """Endpoints from a variable, comma-separated; each checked as the flags are (ValueError naming it)."""
    raw = os.environ.get(name, "").strip()
    out = [e.strip() for e in raw.split(",") if e.strip()] or None
    check = endpoint(listen=name.endswith("LISTEN"))
    for e in out or ():
        try:
            check(e)
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"${name}: {exc}") from None
    return out


def _env(name: str) -> str | None:
    return os.environ.get(name, "").strip() or None


def _read_password(path: str, where: str) -> str:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"password file not found: {p} ({where})")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read password file {p} ({where}): {getattr(exc, 'strerror', None) or exc}") from None
    lines = text.splitlines()
    password = lines[0] if lines else ""
    if not password:
        raise ValueError(f"password file {p} ({where}) is empty: its first line is the password")
    return password


def credentials(a: dict, user: str | None = None, password_file: str | None = None) -> dict | None:
    """{"user", "password"} from keywords, flags (`a`: vars of the parsed args) or the environment;
    None when no user is given.  Raises ValueError naming what is missing (never the password)."""
    user = user or a.get("user") or _env("BEAMLOCK_USER")
    flag_file = password_file or a.get("password_file")
    if not user:
        if flag_file:
            raise ValueError("--password-file needs --user (or $BEAMLOCK_USER)")
        return None  # a password in the environment alone is no login (compose names a file for everyone)
    if flag_file:
        password = _read_password(flag_file, "--password-file")
    elif _env("BEAMLOCK_PASSWORD_FILE"):
        password = _read_password(_env("BEAMLOCK_PASSWORD_FILE"), "$BEAMLOCK_PASSWORD_FILE")
    elif os.environ.get("BEAMLOCK_PASSWORD"):
        password = os.environ["BEAMLOCK_PASSWORD"]
    else:
        raise ValueError(f"user {user!r} has no password: give --password-file FILE, or $BEAMLOCK_PASSWORD_FILE "
                         "(or $BEAMLOCK_PASSWORD)")
    return {"user": user, "password": _Secret(password)}


def tls_settings(a: dict, root_ca: str | None = None, cert: str | None = None, key: str | None = None) -> dict | None:
    """transport/link/tls settings of a client from keywords, flags or the environment; None if none."""
    root_ca = root_ca or a.get("tls_root_ca") or _env("BEAMLOCK_TLS_ROOT_CA")
    cert = cert or a.get("tls_cert") or _env("BEAMLOCK_TLS_CERT")
    key = key or a.get("tls_key") or _env("BEAMLOCK_TLS_KEY")
    tls: dict = {}
    for what, path in (("TLS root CA", root_ca), ("TLS client certificate", cert), ("TLS client key", key)):
        if path and not Path(path).is_file():
            raise ValueError(f"{what} file not found: {path}")
    if root_ca:
        tls["root_ca_certificate"] = str(root_ca)
    if bool(cert) != bool(key):
        raise ValueError("mutual TLS needs both a client certificate and its key "
                         "(--tls-cert and --tls-key, or $BEAMLOCK_TLS_CERT and $BEAMLOCK_TLS_KEY)")
    if cert:
        # The client presents its certificate only with enable_mtls (checked with zenoh 1.10.2).
        tls.update(connect_certificate=str(cert), connect_private_key=str(key), enable_mtls=True)
    return tls or None


def zenoh_settings(args: argparse.Namespace | None = None, *, mode: str | None = None,
                   connect: list[str] | None = None, listen: list[str] | None = None,
                   config_file: str | None = None, wait_for_router: bool = True,
                   lease_ms: int = 2000, user: str | None = None, password_file: str | None = None,
                   tls_root_ca: str | None = None, tls_cert: str | None = None,
                   tls_key: str | None = None) -> dict:
    """The effective settings as a plain map (testable without zenoh)."""
    a = vars(args) if args is not None else {}
    mode = mode or a.get("mode") or os.environ.get("BEAMLOCK_MODE") or "client"
    connect = connect or a.get("connect") or _env_list("BEAMLOCK_CONNECT")
    listen = listen or a.get("listen") or _env_list("BEAMLOCK_LISTEN")
    config_file = config_file or a.get("zenoh_config") or os.environ.get("BEAMLOCK_ZENOH_CONFIG")
    login = credentials(a, user, password_file)
    tls = tls_settings(a, tls_root_ca, tls_cert, tls_key)
    if config_file:
        p = Path(config_file)
        if not p.is_file():
            raise ValueError(f"zenoh config file not found: {p}")
        # The file is the base: only what a flag or the environment says explicitly goes over it.
        settings: dict = {"__file__": str(p)}
        explicit_mode = (a.get("mode") or os.environ.get("BEAMLOCK_MODE"))
        if explicit_mode:
            settings["mode"] = explicit_mode
        if connect:
            settings["connect"] = {"endpoints": connect}
        if listen:
            settings["listen"] = {"endpoints": listen}
        _add_security(settings, login, tls)
        add_limits(settings)
        return settings
    settings = {"mode": mode, "scouting": {"multicast": {"enabled": False}}}
    if connect or mode == "client":
        settings["connect"] = {"endpoints": connect or [DEFAULT_ENDPOINT]}
        if wait_for_router:
            # Block until the router is up instead of failing at once; reconnect quickly after a cut.
            settings["connect"]["timeout_ms"] = -1
            settings["connect"]["retry"] = {"period_init_ms": 100, "period_max_ms": 500,
                                            "period_increase_factor": 1.5}
    if listen:
        settings["listen"] = {"endpoints": listen}
    # A short lease so a hung process's liveliness token goes within 2 s.
    settings["transport"] = {"link": {"tx": {"lease": lease_ms}}}
    _add_security(settings, login, tls)
    add_limits(settings)
    return settings


def add_limits(settings: dict) -> None:
    """Every session's and router's own bounds: no shared memory (zenoh 1.10 keeps each sender's 16 MiB
    pool mapped for good: a client sending large messages grew its peers by 16 MiB a session) and no
    message larger than beamlock's largest payload (docs/SECURITY.md section 10)."""
    transport = settings.setdefault("transport", {})
    transport["shared_memory"] = {"enabled": False}
    transport.setdefault("link", {}).setdefault("rx", {})["max_message_size"] = MAX_MESSAGE_BYTES


def _add_security(settings: dict, login: dict | None, tls: dict | None) -> None:
    if login:
        settings.setdefault("transport", {})["auth"] = {"usrpwd": login}
    if tls:
        settings.setdefault("transport", {}).setdefault("link", {})["tls"] = tls


def make_config(settings: dict):
    """A zenoh.Config from zenoh_settings()."""
    import zenoh

    settings = dict(settings)
    path = settings.pop("__file__", None)
    conf = zenoh.Config.from_file(path) if path else zenoh.Config()
    for key, value in _flatten(settings):
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(settings: dict):
    """A zenoh session from zenoh_settings(); a failure is a ConnectionError whose text says why
    (open_error_reason): the one place outside the runtime that opens one, for the tools on top."""
    import zenoh

    try:
        return zenoh.open(make_config(settings))
    except Exception as exc:
        raise ConnectionError(open_error_reason(settings, exc)) from None


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict) and k not in ("retry",):
            yield from _flatten(v, key)
        else:
            yield key, v


def _host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint, None for anything else."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return None
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host, _, port = rest.rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def port_open(host: str, port: int, timeout: float = 0.5) -> bool:
    """Whether anything accepts a TCP connection there (the launcher's and the CLI's probe too)."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def open_error_reason(settings: dict, exc: BaseException | None = None) -> str:
    """One line saying why zenoh.open(make_config(settings)) failed.  Zenoh says "Unable to connect
    to any of [...]" alike for no router, a refused login and a failed TLS handshake; this tells them
    apart by whether anything listens on the endpoints (never showing the password)."""
    endpoints = list(settings.get("connect", {}).get("endpoints", []))
    where = ", ".join(endpoints) or settings.get("__file__", "the configured endpoints")
    reachable = [e for e in endpoints if (hp := _host_port(e)) and port_open(*hp)]
    if endpoints and not reachable:
        return f"no zenoh router at {where}"
    usrpwd = settings.get("transport", {}).get("auth", {}).get("usrpwd")
    tls = settings.get("transport", {}).get("link", {}).get("tls", {})
    reasons = []
    if usrpwd:
        reasons.append(f"the login as {usrpwd['user']!r} was refused (wrong user or password, a user the "
                       "router's dictionary does not have, or a router without logins, which refuses any: "
                       "then give no user)")
    else:
        reasons.append("it may require a login: give --user and --password-file, or $BEAMLOCK_USER and "
                       "$BEAMLOCK_PASSWORD_FILE")
    if any(e.startswith("tls/") for e in reachable):
        if not tls.get("root_ca_certificate"):
            reasons.append("no root CA is given for its tls/ endpoint ($BEAMLOCK_TLS_ROOT_CA)")
        else:
            reasons.append("or the TLS handshake failed (a CA that did not sign the router's certificate, a "
                           "name or address not in it, or mutual TLS without $BEAMLOCK_TLS_CERT/"
                           "$BEAMLOCK_TLS_KEY)")
    elif any(e.startswith("tcp/") for e in reachable):
        reasons.append("or it listens with TLS there (use a tls/ endpoint)")
    target = ", ".join(reachable) if reachable else where
    return f"the zenoh router at {target} refused the session: " + "; ".join(reasons)
