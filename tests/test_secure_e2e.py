"""Identity and access on the router (docs/SECURITY.md): the shipped deploy/router-secure.json5,
router-tls.json5 and router-mtls.json5, run as real routers on free loopback ports with a
password dictionary, client passwords and certificates made under tmp_path.

- a session without credentials, with a wrong password or as an unknown user cannot open, and
  `beamlock status` says why in one line with exit status 2;
- every role's allowed and denied messages, with raw zenoh sessions (the role table);
- the real mount and sim processes logged in as themselves: an observer's or another service's goto
  never arrives (nothing moves), an operator's or the agent's does, and the observer reads the
  mount's telemetry; no login but the mount's moves the simulated dish; an operator cannot steer a
  session the agent's login owns, even under the agent's `src`;
- over TLS: a client with the test CA drives the mount end to end, one without it cannot connect;
  with mutual TLS a client without a certificate is refused.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import ROOT, SITE, Collector, wait_until
from beamlock.certs import main as certs_main, make_certs
from services.bus import Bus, BusError
from services.router_acl import ROLES, may_ask
from services.launcher import free_port, port_open
from services.zenoh_conf import make_config, open_error_reason, zenoh_settings
from shared.protocol.keys import SERVICES, Keys, signed
from shared.protocol.messages import Command, HwGoto, MountGoto, MountState, Reply
from shared.protocol.schema import decode
from shared.protocol.subjects import EXAMPLE_CHUNK, SERVICE_PROCESSES, SUBJECTS

pytestmark = pytest.mark.e2e

KEYS = Keys(SITE)
P = KEYS.prefix
DEPLOY = ROOT / "deploy"
CRED_VARS = ("BEAMLOCK_USER", "BEAMLOCK_PASSWORD", "BEAMLOCK_PASSWORD_FILE", "BEAMLOCK_TLS_ROOT_CA",
             "BEAMLOCK_TLS_CERT", "BEAMLOCK_TLS_KEY", "BEAMLOCK_ZENOH_CONFIG", "BEAMLOCK_CONNECT", "BEAMLOCK_MODE")
# Where the shipped configurations expect their files (compose mounts them there).
DICTIONARY_PATH = "/etc/zenoh/beamlock/passwords"
CERTS_PATH = "/etc/zenoh/beamlock/certs/"


# --------------------------------------------------------------------------
# Files: a dictionary, a password file per role, certificates, the configurations pointing at them


@dataclass
class Secrets:
    dir: Path
    passwords: dict[str, str]
    certs: Path

    def password_file(self, user: str) -> str:
        return str(self.dir / f"{user}.password")

    def conf(self, name: str) -> Path:
        return self.dir / f"{name}.json5"


@pytest.fixture(scope="module", autouse=True)
def no_credentials_in_env():
    """Nothing from the caller's shell: every credential here is given explicitly."""
    with pytest.MonkeyPatch.context() as mp:
        for var in CRED_VARS:
            mp.delenv(var, raising=False)
        yield


@pytest.fixture(scope="module")
def sec(tmp_path_factory) -> Secrets:
    d = tmp_path_factory.mktemp("secure")
    passwords = {u: f"{u}-{secrets.token_urlsafe(12)}" for u in ROLES}
    (d / "passwords").write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    for u, p in passwords.items():
        (d / f"{u}.password").write_text(p + "\n")
    (d / "wrong.password").write_text("not-the-password\n")
    certs = d / "certs"
    make_certs(certs)
    for name in ("router-secure", "router-tls", "router-mtls"):
        text = (DEPLOY / f"{name}.json5").read_text()
        assert DICTIONARY_PATH in text, f"{name}.json5 no longer reads its dictionary from {DICTIONARY_PATH}"
        text = text.replace(DICTIONARY_PATH, str(d / "passwords"))
        if name != "router-secure":
            assert CERTS_PATH in text, name
            text = text.replace(CERTS_PATH, f"{certs}/")
        (d / f"{name}.json5").write_text(text)
    return Secrets(d, passwords, certs)


def start_router(bench, conf: Path, scheme: str = "tcp") -> str:
    port = free_port()
    endpoint = f"{scheme}/127.0.0.1:{port}"
    p = bench.spawn(conf.stem, [sys.executable, "-m", "services.router", "--zenoh-config", str(conf),
                                "--listen", endpoint])
    wait_until(lambda: port_open("127.0.0.1", port) or p.popen.poll() is not None, 20, f"the {conf.stem} router")
    assert p.popen.poll() is None, p.output()
    return endpoint


def settings_as(sec: Secrets, endpoint: str, user: str | None, password_file: str | None = None,
                tls: str = "", **tls_files) -> dict:
    """Client settings as `user` (its own password file unless another is given); tls="ca" adds the
    test CA, tls="mtls" the CA and the client certificate."""
    if user and password_file is None:
        password_file = sec.password_file(user)
    if tls in ("ca", "mtls"):
        tls_files.setdefault("tls_root_ca", str(sec.certs / "ca.pem"))
    if tls == "mtls":
        tls_files.update(tls_cert=str(sec.certs / "client.pem"), tls_key=str(sec.certs / "client-key.pem"))
    return zenoh_settings(mode="client", connect=[endpoint], wait_for_router=False, user=user,
                          password_file=password_file, **tls_files)


def open_as(bench, sec: Secrets, endpoint: str, user: str | None, **kw):
    import zenoh

    s = zenoh.open(make_config(settings_as(sec, endpoint, user, **kw)))
    bench.sessions.append(s)  # closed by the bench, before its processes stop
    return s


def refused(sec: Secrets, endpoint: str, user: str | None, **kw) -> str:
    """Assert that the session cannot open; the one-line reason open_error_reason gives."""
    import zenoh

    settings = settings_as(sec, endpoint, user, **kw)
    with pytest.raises(Exception) as info:
        zenoh.open(make_config(settings)).close()
    reason = open_error_reason(settings, info.value)
    assert "\n" not in reason and sec.passwords.get(user or "", "?") not in reason
    return reason


def raw_state(session, service: str) -> dict:
    replies = [r for r in session.get(KEYS.state(service), timeout=5.0) if r.ok is not None]
    assert replies, f"no {service} state"
    return decode(replies[0].ok.payload.to_bytes())[1].state


def wait_services(session, *services: str, timeout: float = 30.0, procs=()) -> None:
    from beamlock.client import live_services

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in procs:
            assert p.popen.poll() is None, f"{p.name} exited with {p.popen.returncode}:\n{p.output()}"
        if set(services) <= set(live_services(session, SITE, wait_s=0.5, need=services)):
            return
    raise AssertionError(f"{services} not alive after {timeout} s:\n" + "\n".join(p.output() for p in procs))


def wait_mount_ready(session) -> None:
    """A mount started before the sim is in FAULT until its driver reaches the sim (it asks every second)."""
    wait_until(lambda: raw_state(session, "mount")["state"] != "FAULT", 10, "the mount's driver reaching the sim")


def spawn_service(bench, sec: Secrets, name: str, endpoint: str, *args: str, user: str | None = None,
                  via_env: bool = False, tls_env: dict[str, str] | None = None):
    """A service process logged in as `user` (its own login: the service's name): by flags, or by
    $BEAMLOCK_USER/$BEAMLOCK_PASSWORD_FILE (set only while it is spawned: it inherits them)."""
    user = user or name
    argv = [sys.executable, "-m", f"{name}_svc", "--connect", endpoint, "--site", SITE, *args]
    env = dict(tls_env or {})
    if via_env:
        env.update(BEAMLOCK_USER=user, BEAMLOCK_PASSWORD_FILE=sec.password_file(user))
    else:
        argv += ["--user", user, "--password-file", sec.password_file(user)]
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        return bench.spawn(name, argv)


def goto(x: float, y: float, bus: Bus) -> MountGoto:
    return MountGoto(commander=bus.src, x_deg=x, y_deg=y, track=False)


# --------------------------------------------------------------------------
# The stack behind the secured router: mount and sim processes, each with its own login


@dataclass
class Stack:
    endpoint: str
    op: object  # the operator's zenoh session


@pytest.fixture(scope="module")
def secure_stack(module_bench, sec) -> Stack:
    endpoint = start_router(module_bench, sec.conf("router-secure"))
    sim = spawn_service(module_bench, sec, "sim", endpoint, "--speed", "0")
    mount = spawn_service(module_bench, sec, "mount", endpoint, via_env=True)
    op = open_as(module_bench, sec, endpoint, "operator")
    wait_services(op, "sim", "mount", procs=(sim, mount))
    wait_mount_ready(op)
    return Stack(endpoint, op)


def test_no_session_opens_without_valid_credentials(module_bench, sec, secure_stack):
    ep = secure_stack.endpoint
    no_login = refused(sec, ep, None)
    assert f"router at {ep} refused the session" in no_login and "--user" in no_login
    wrong = refused(sec, ep, "operator", password_file=str(sec.dir / "wrong.password"))
    assert "login as 'operator' was refused" in wrong
    other_role = refused(sec, ep, "observer", password_file=sec.password_file("operator"))
    assert "refused" in other_role
    assert "refused" in refused(sec, ep, "nobody", password_file=sec.password_file("operator"))
    # The right password opens, for every role.
    for user in ROLES:
        open_as(module_bench, sec, ep, user).close()
    # Nothing listening is said as such.
    assert open_error_reason(settings_as(sec, f"tcp/127.0.0.1:{free_port()}", None)).startswith("no zenoh router")


def test_a_router_without_logins_refuses_a_session_that_logs_in(module_bench, sec):
    """Checked with zenoh 1.10.2: credentials are for a router that asks for them, and only for one."""
    endpoint = module_bench.router()  # deploy/router.json5's kind: no auth
    open_as(module_bench, sec, endpoint, None).close()
    assert "a router without logins" in refused(sec, endpoint, "operator")


def _beamlock(*args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "beamlock", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, **env))


def test_beamlock_status_on_the_secured_router(sec, secure_stack):
    ep = secure_stack.endpoint
    status = ("status", "--connect", ep, "--site", SITE)
    cases = {
        "no login": {},
        "wrong password": dict(BEAMLOCK_USER="observer", BEAMLOCK_PASSWORD="not-the-password"),
        "missing password file": dict(BEAMLOCK_USER="observer", BEAMLOCK_PASSWORD_FILE=str(sec.dir / "missing")),
    }
    for what, env in cases.items():
        r = _beamlock(*status, **env)
        err = r.stderr.strip()
        assert r.returncode == 2, (what, r.returncode, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and len(err.splitlines()) == 1, (what, r.stderr)
        assert ep in err or "password file not found" in err, (what, err)
        assert "not-the-password" not in r.stderr + r.stdout
    assert "password file not found" in _beamlock(*status, **cases["missing password file"]).stderr
    # An observer (the password from a file named in the environment) sees the services.
    ok = _beamlock(*status, "--json", BEAMLOCK_USER="observer", BEAMLOCK_PASSWORD_FILE=sec.password_file("observer"))
    assert ok.returncode == 0, ok.stderr
    assert {"mount", "sim"} <= {row["service"] for row in json.loads(ok.stdout)}
    assert sec.passwords["observer"] not in ok.stderr + ok.stdout


def test_only_allowed_roles_command_the_real_mount(module_bench, sec, secure_stack):
    ep, op = secure_stack.endpoint, secure_stack.op
    ob = open_as(module_bench, sec, ep, "observer")
    sv = open_as(module_bench, sec, ep, "sdr")  # a service's login: not the mount's commander
    ag = open_as(module_bench, sec, ep, "agent")
    op_bus, ob_bus, sv_bus, ag_bus = (Bus(s, KEYS, "cli", f"sec-{n}", login=n) for s, n in
                                      ((op, "operator"), (ob, "observer"), (sv, "sdr"), (ag, "agent")))
    seen_by_observer = Collector(ob, KEYS.tm("mount", "state"))  # an exact key: a wildcard would be denied
    puts_on_cmd = []
    spy = op.declare_subscriber(f"{P}/mount/cmd/**", lambda s: puts_on_cmd.append(str(s.key_expr)))
    time.sleep(0.3)  # the subscriptions reach the router (nothing below waits on them otherwise)

    moves0 = raw_state(op, "sim")["moves"]
    mount0 = raw_state(op, "mount")
    n_tm = len(seen_by_observer.items)

    # Observer and a service: no command of the mount or the agent arrives (no reply at all), signed with their
    # own login or another's.
    t0 = time.monotonic()
    for bus in (ob_bus, sv_bus):
        for key, msg in ((KEYS.cmd("mount", "goto"), goto(6.0, 11.0, bus)),
                         (KEYS.cmd("mount", "goto", "agent"), goto(6.0, 11.0, bus)),
                         (KEYS.cmd("mount", "goto", "operator"), goto(6.0, 11.0, bus)),
                         (KEYS.cmd("mount", "stow"), Command(commander=bus.src)),
                         (KEYS.cmd("mount", "stop"), Command(commander=bus.src)),
                         (KEYS.cmd("agent", "stop"), Command(commander=bus.src))):
            with pytest.raises(BusError, match="no answer"):
                bus.request(key, msg, timeout=3.0)
    # The agent may goto, stop, stow and heartbeat; never home, nor anything as the operator.
    with pytest.raises(BusError, match="no answer"):
        ag_bus.request(KEYS.cmd("mount", "home"), Command(commander=ag_bus.src), timeout=3.0)
    with pytest.raises(BusError, match="no answer"):
        ag_bus.request(KEYS.cmd("mount", "goto", "operator"), goto(6.0, 11.0, ag_bus), timeout=3.0)
    assert time.monotonic() - t0 < 6.0, "a denied request gets no reply and no wait: no route to a queryable"
    # A put on a command key is dropped as silently; the operator's own arrives.
    ob.put(signed(KEYS.cmd("mount", "goto"), "observer"), b"observer")
    sv.put(signed(KEYS.cmd("mount", "goto"), "sdr"), b"services")
    op.put(KEYS.cmd("mount", "stop"), b"operator")
    wait_until(lambda: puts_on_cmd, 5, "the operator's put")
    time.sleep(0.2)
    assert puts_on_cmd == [KEYS.cmd("mount", "stop")]

    # No login but the mount's (and the operator's) reaches the simulated hardware: a service's goto there
    # gets no answer.
    hw_goto = HwGoto(axis1_deg=20.0, axis2_deg=20.0, rate1_deg_s=1.0, rate2_deg_s=1.0)
    for bus in (sv_bus, ag_bus, ob_bus):
        with pytest.raises(BusError, match="no answer"):
            bus.request(KEYS.hw("mount", "goto"), hw_goto, timeout=2.0)

    # Nothing moved: the sim made no move, the mount's state is what it was, no telemetry followed.
    assert raw_state(op, "sim")["moves"] == moves0
    assert raw_state(op, "mount") == mount0
    assert len(seen_by_observer.items) == n_tm

    # The operator's goto arrives and moves the dish; the observer reads the telemetry of it.
    r = op_bus.request(KEYS.cmd("mount", "goto"), goto(5.0, 10.0, op_bus), timeout=10.0)
    assert isinstance(r, Reply) and r.accepted, r
    arrived = seen_by_observer.wait_for(lambda m: isinstance(m, MountState) and m.cmd_id == r.cmd_id and m.arrived,
                                        what="the operator's goto arriving, seen by the observer")
    assert (arrived.measured_x_deg, arrived.measured_y_deg) == pytest.approx((5.0, 10.0), abs=0.05)
    assert raw_state(op, "sim")["moves"] == moves0 + 1
    # The agent's goto arrives too: a tracking one, which makes the session the agent login's.
    agent_goto = MountGoto(commander=ag_bus.src, x_deg=7.0, y_deg=12.0, track=True)
    r = ag_bus.request(KEYS.cmd("mount", "goto"), agent_goto, timeout=10.0)
    assert r.accepted, r
    seen_by_observer.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived, what="the agent's goto arriving")
    assert raw_state(op, "sim")["moves"] == moves0 + 2
    # The operator cannot steer it, not even under the agent's src (before, the mount went by src alone).
    forged = MountGoto(commander=ag_bus.src, x_deg=3.0, y_deg=20.0, track=True)
    impostor = Bus(op, KEYS, "cli", "sec-op2", login="operator")
    impostor.src = ag_bus.src
    r = impostor.request(KEYS.cmd("mount", "goto"), forged, timeout=10.0)
    assert not r.accepted and "login agent" in r.reason and "login operator" in r.reason, r
    st = raw_state(op, "mount")
    assert st["tracking"] and st["commander"] == ag_bus.src and st["commanded_x_deg"] == pytest.approx(7.0)
    assert raw_state(op, "sim")["moves"] == moves0 + 2
    # The agent goes on; its stop ends the session, and the operator's stop would have too (a stop is safety).
    r = ag_bus.request(KEYS.cmd("mount", "goto"), MountGoto(commander=ag_bus.src, x_deg=7.5, y_deg=12.0, track=True),
                       timeout=10.0)
    assert r.accepted, r
    r = op_bus.request(KEYS.cmd("mount", "stop"), Command(commander=op_bus.src, reason="test over"), timeout=10.0)
    assert r.accepted and not raw_state(op, "mount")["tracking"]
    spy.undeclare()
    seen_by_observer.close()


# --------------------------------------------------------------------------
# Every role, message by message, with raw sessions on a router of its own (nothing else on it)

# Every telemetry and request key of shared/protocol/subjects.py (after beamlock/<site>/; a worker is w1, each service
# process's state); who may do what with them is written out below, not derived.  A command is asked signed with the
# asker's own login (by/<login>, as its bus sends it) and served with any signature after it (cmd/<verb>/**).
TM = tuple(s.key for s in SUBJECTS if s.direction == "telemetry")
REQUESTS = tuple(dict.fromkeys(k.split("/", 2)[2].replace(EXAMPLE_CHUNK, "w1")
                               for s in SUBJECTS if s.is_request for k in s.examples()))
STATES = tuple(k for k in REQUESTS if k.endswith("/state"))
AGENT_ASKS = {"mount/cmd/goto", "mount/cmd/stop", "mount/cmd/stow", "mount/cmd/heartbeat", "sdr/cmd/dwell",
              "sdr/cmd/reset", "sdr/cmd/record", "sdr/cmd/record_stop", "sim/cmd/load", "sim/query/truth",
              "ephemeris/query/position", "trainer/query/models", "trainer/query/model", "trainer/query/jobs"}
TOKEN_SERVICES = SERVICES  # the CLI's too: no role but the operator's may declare it
EVERYONE_ASKS = {*STATES, "*/state"}
NOBODY = {"observer": set()}

EXPECTED = {
    "publish": {"operator": set(TM), "agent": {"agent/tm/status", "agent/tm/step"}, "mount": {"mount/tm/state"},
                "sdr": {"sdr/tm/snr"}, "trainer": {"trainer/tm/progress"},
                "worker": {"trainer/tm/progress"},  # its jobs' progress, under the board's key
                **{r: set() for r in ("ephemeris", "sim", "study", "viewer", "observer")}},
    "ask": {r: EVERYONE_ASKS | more for r, more in {
        "operator": set(REQUESTS), "agent": AGENT_ASKS,
        # each `sim` driver its own hardware: only the mount moves the simulated dish
        "mount": {"sim/hw/mount/goto", "sim/hw/mount/stop", "sim/hw/mount/home", "sim/hw/mount/read"},
        "sdr": {"sim/hw/sdr/iq"}, "viewer": {"ephemeris/query/position"},
        # the board to its workers, a worker's reports to the board: not submit or cancel
        "trainer": {"worker/at/w1/run", "worker/at/w1/cancel"},
        "worker": {"trainer/cmd/checkpoint", "trainer/cmd/job_end"},
        "ephemeris": set(), "sim": set(), "study": set(), "observer": set()}.items()},
    "serve": {"mount": {"mount/cmd/goto", "mount/cmd/stop", "mount/cmd/stow", "mount/cmd/home", "mount/cmd/heartbeat",
                        "mount/state"},
              "sdr": {"sdr/cmd/dwell", "sdr/cmd/reset", "sdr/cmd/record", "sdr/cmd/record_stop", "sdr/state"},
              "ephemeris": {"ephemeris/query/position", "ephemeris/state"},
              "sim": {"sim/cmd/load", "sim/query/truth", "sim/hw/mount/goto", "sim/hw/mount/stop", "sim/hw/mount/home",
                      "sim/hw/mount/read", "sim/hw/sdr/iq", "sim/state"},
              "agent": {"agent/cmd/start", "agent/cmd/stop", "agent/cmd/model", "agent/state"},
              "trainer": {"trainer/query/models", "trainer/query/model", "trainer/query/jobs", "trainer/cmd/submit",
                          "trainer/cmd/cancel", "trainer/cmd/checkpoint", "trainer/cmd/job_end", "trainer/state"},
              "worker": {"worker/at/w1/run", "worker/at/w1/cancel", "worker/at/w1/state", "worker/state"},
              "study": {"study/state"}, "viewer": {"viewer/state"}, **NOBODY},
    "token": {**{svc: {svc} for svc in SERVICE_PROCESSES}, **NOBODY},
}


def _asked(key: str, login: str) -> str:
    """A request's key as `login`'s bus sends it: a command signed by/<login>."""
    return signed(f"{P}/{key}", login) if "/cmd/" in key else f"{P}/{key}"


def _served(key: str) -> str:
    """What a request's owner declares its queryable on: a command's with any signature after it."""
    return f"{P}/{key}/**" if "/cmd/" in key else f"{P}/{key}"



GRACE_S = 0.3  # how long a denied message is given to turn up anyway, once the allowed ones have


def _settle(pred, timeout: float = 10.0, step=None) -> None:
    """Wait until pred() (running step() between tries, e.g. to publish again), then a grace period for
    anything that should not come; no error on a timeout: the caller's comparison shows what is missing."""
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        if step:
            step()
        time.sleep(0.1)
    time.sleep(GRACE_S)


def _last_allowed(keys, allowed) -> str | None:
    """The last key declared that should get through: once it has, the ones declared before it have too."""
    return next((k for k in reversed(keys) if k in allowed), None)


def _role_matrix(sessions: dict) -> dict:
    op = sessions["operator"]
    out: dict = {}

    def tail(key) -> str:
        return str(key)[len(P) + 1:]

    # Who may publish: the operator listens on each exact key, everyone puts on each (again, until every
    # allowed put has come through: the subscriptions take a moment to reach the router).
    got: set = set()
    subs = [op.declare_subscriber(f"{P}/{k}", lambda s: got.add((s.payload.to_bytes().decode(), tail(s.key_expr))))
            for k in TM]
    want = {(u, k) for u, keys in EXPECTED["publish"].items() for k in keys}

    def publish_all():
        for user, s in sessions.items():
            for k in TM:
                s.put(f"{P}/{k}", user.encode())

    _settle(lambda: want <= got, step=publish_all)
    out["publish"] = {u: {k for uu, k in got if uu == u} for u in sessions}
    for sub in subs:
        sub.undeclare()

    def unsigned(key) -> str:
        head, by, _ = tail(key).rpartition("/by/")
        return head if by else tail(key)

    def answered(s, key, login) -> set:
        return {unsigned(r.ok.key_expr) for r in s.get(_asked(key, login), timeout=2.0) if r.ok is not None}

    def serve(s, keys, body):
        # A command is answered on the key asked (its signature included), anything else on its own key.
        return [s.declare_queryable(_served(k), lambda q, k=k: q.reply(q.key_expr if "/cmd/" in k else f"{P}/{k}",
                                                                      body)) for k in keys]

    # Who may ask: the operator serves every request key and answers on it.
    qs = serve(op, REQUESTS, b"op")
    control = _last_allowed(REQUESTS, EXPECTED["ask"]["observer"])
    _settle(lambda: answered(sessions["observer"], control, "observer"), 10)
    out["ask"] = {u: {k for k in (*REQUESTS, "*/state") if answered(s, k, u)} for u, s in sessions.items()}
    for q in qs:
        q.undeclare()

    # Who may serve: each role in turn serves every request key (on its own key); the operator asks.
    out["serve"], out["serve_all_states"] = {}, {}
    for user, s in sessions.items():
        if user == "operator":
            continue
        qs = serve(s, REQUESTS, b"x")
        control = _last_allowed(REQUESTS, EXPECTED["serve"][user])
        _settle(lambda: control is None or answered(op, control, "operator"), 10)
        out["serve"][user] = {k for k in REQUESTS if answered(op, k, "operator")}
        out["serve_all_states"][user] = answered(op, "*/state", "operator")
        for q in qs:
            q.undeclare()
        _settle(lambda: not answered(op, "*/state", "operator"), 5)  # gone before the next role declares its own

    # Liveliness: who may declare which service's token (the operator watches), and who sees one.
    seen: set = set()
    watch = op.liveliness().declare_subscriber(f"{P}/alive/**", lambda smp: seen.add(tail(smp.key_expr)),
                                               history=True)
    tokens = [s.liveliness().declare_token(f"{P}/alive/{svc}/{user}") for user, s in sessions.items()
              if user != "operator" for svc in TOKEN_SERVICES]
    want = {f"alive/{svc}/{u}" for u, svcs in EXPECTED["token"].items() for svc in svcs}
    _settle(lambda: want <= seen)
    out["token"] = {u: {k.split("/")[1] for k in seen if k.endswith("/" + u)} for u in sessions if u != "operator"}
    for tok in tokens:
        tok.undeclare()
    watch.undeclare()
    op_token = op.liveliness().declare_token(f"{P}/alive/cli/operator")
    watchers: set = set()
    ws = [s.liveliness().declare_subscriber(f"{P}/alive/**", lambda smp, u=u: watchers.add(u), history=True)
          for u, s in sessions.items()]
    _settle(lambda: len(watchers) == len(sessions))
    out["watch"] = set(watchers)
    for w in ws:
        w.undeclare()
    op_token.undeclare()
    return out


def test_every_role_message_by_message(module_bench, sec):
    endpoint = start_router(module_bench, sec.conf("router-secure"))
    sessions = {u: open_as(module_bench, sec, endpoint, u) for u in ROLES}
    result = _role_matrix(sessions)
    for section, expected in EXPECTED.items():
        assert result[section] == expected, (section, result[section])
    # `beamlock status`'s wildcard get reaches each service that serves its state (the rule that lets the
    # query out to them includes beamlock/*/*/state), and the agent's state only from the agent.
    assert result["serve_all_states"] == {**{svc: {f"{svc}/state"} for svc in SERVICE_PROCESSES}, "observer": set()}
    assert result["watch"] == set(ROLES)
    # What a caller that got no answer says (Bus.refusal_hint) is what this router did.
    assert {u: {k for k in (*REQUESTS, "*/state") if may_ask(u, f"{P}/{k}")} for u in ROLES} == result["ask"]

    # Subscriptions, one per session: exact keys and beamlock/<site>/*/tm/* for everyone; beamlock/<site>/**
    # is not included in the telemetry rule and is denied to all but the operator.
    received: dict = {}
    subs = []
    for user in ROLES:
        for pattern in ("mount/tm/state", "*/tm/*", "**"):
            s = open_as(module_bench, sec, endpoint, user)
            subs.append(s.declare_subscriber(f"{P}/{pattern}",
                                             lambda smp, key=(user, pattern): received.setdefault(key, True)))
    expected = {(u, p) for u in ROLES for p in ("mount/tm/state", "*/tm/*")} | {("operator", "**")}

    def publish():
        for k in ("mount/tm/state", "agent/tm/status"):
            sessions["operator"].put(f"{P}/{k}", b"op")

    _settle(lambda: expected <= set(received), step=publish)
    assert set(received) == expected


# --------------------------------------------------------------------------
# TLS and mutual TLS


def test_tls_router_end_to_end(module_bench, sec):
    endpoint = start_router(module_bench, sec.conf("router-tls"), "tls")
    ca = str(sec.certs / "ca.pem")
    sim = spawn_service(module_bench, sec, "sim", endpoint, "--speed", "0", "--tls-root-ca", ca)
    mount = spawn_service(module_bench, sec, "mount", endpoint, via_env=True, tls_env={"BEAMLOCK_TLS_ROOT_CA": ca})
    op = open_as(module_bench, sec, endpoint, "operator", tls="ca")
    wait_services(op, "sim", "mount", procs=(sim, mount))
    wait_mount_ready(op)
    bus = Bus(op, KEYS, "cli", "tls-op", login="operator")
    states = Collector(op, KEYS.tm("mount", "state"))
    moves0 = raw_state(op, "sim")["moves"]
    r = bus.request(KEYS.cmd("mount", "goto"), goto(4.0, 9.0, bus), timeout=10.0)
    assert r.accepted, r
    states.wait_for(lambda m: m.cmd_id == r.cmd_id and m.arrived, what="the goto arriving over TLS")
    assert raw_state(op, "sim")["moves"] == moves0 + 1
    states.close()

    # Without the CA, or with another CA, no session; nor over plain TCP to the TLS port.
    assert "no root CA" in refused(sec, endpoint, "operator")
    other = sec.dir / "other-ca"
    make_certs(other)
    assert "TLS handshake failed" in refused(sec, endpoint, "operator", tls_root_ca=str(other / "ca.pem"))
    assert "refused" in refused(sec, endpoint.replace("tls/", "tcp/"), "operator")
    # The right CA but no login: refused too.
    assert "refused" in refused(sec, endpoint, None, tls="ca")


def test_mutual_tls_refuses_a_client_without_a_certificate(module_bench, sec, monkeypatch):
    endpoint = start_router(module_bench, sec.conf("router-mtls"), "tls")
    assert "TLS" in refused(sec, endpoint, "operator", tls="ca")
    open_as(module_bench, sec, endpoint, "operator", tls="mtls").close()
    # The same from the environment: $BEAMLOCK_TLS_ROOT_CA, $BEAMLOCK_TLS_CERT, $BEAMLOCK_TLS_KEY.
    monkeypatch.setenv("BEAMLOCK_TLS_ROOT_CA", str(sec.certs / "ca.pem"))
    monkeypatch.setenv("BEAMLOCK_TLS_CERT", str(sec.certs / "client.pem"))
    monkeypatch.setenv("BEAMLOCK_TLS_KEY", str(sec.certs / "client-key.pem"))
    open_as(module_bench, sec, endpoint, "observer").close()
    # A client certificate from another CA is refused.
    other = sec.dir / "other-ca-mtls"
    make_certs(other)
    assert "refused" in refused(sec, endpoint, "operator", tls="ca", tls_cert=str(other / "client.pem"),
                                tls_key=str(other / "client-key.pem"))


# --------------------------------------------------------------------------
# The pieces without a router: settings, certificates


def test_credentials_and_tls_settings(tmp_path, monkeypatch):
    pw = tmp_path / "pw"
    pw.write_text("s3cret:with:colons\n")
    s = zenoh_settings(connect=["tcp/127.0.0.1:1"], user="agent", password_file=str(pw))
    assert s["transport"]["auth"]["usrpwd"] == {"user": "agent", "password": "s3cret:with:colons"}
    assert "s3cret" not in repr(s) and "s3cret" not in str(s)
    assert s["transport"]["link"]["tx"]["lease"] == 2000  # the defaults stay
    # From the environment: a file wins over a bare variable; without a user nothing is read.
    monkeypatch.setenv("BEAMLOCK_PASSWORD", "bare")
    monkeypatch.setenv("BEAMLOCK_PASSWORD_FILE", str(pw))
    assert "auth" not in zenoh_settings(connect=["tcp/127.0.0.1:1"])["transport"]
    monkeypatch.setenv("BEAMLOCK_USER", "observer")
    assert zenoh_settings()["transport"]["auth"]["usrpwd"]["password"] == "s3cret:with:colons"
    monkeypatch.delenv("BEAMLOCK_PASSWORD_FILE")
    assert zenoh_settings()["transport"]["auth"]["usrpwd"] == {"user": "observer", "password": "bare"}
    # A flag wins over the environment, and goes over a config file too.
    conf = tmp_path / "z.json5"
    conf.write_text("{mode: 'client'}")
    s = zenoh_settings(config_file=str(conf), user="operator", password_file=str(pw))
    assert s["__file__"] == str(conf) and s["transport"]["auth"]["usrpwd"]["user"] == "operator"
    # Clear errors, never with the password.
    monkeypatch.delenv("BEAMLOCK_PASSWORD")
    with pytest.raises(ValueError, match="has no password"):
        zenoh_settings()
    monkeypatch.setenv("BEAMLOCK_PASSWORD_FILE", str(tmp_path / "nope"))
    with pytest.raises(ValueError, match=r"password file not found: .*nope \(\$BEAMLOCK_PASSWORD_FILE\)"):
        zenoh_settings()
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="is empty"):
        zenoh_settings(password_file=str(tmp_path / "empty"))
    monkeypatch.delenv("BEAMLOCK_USER")
    with pytest.raises(ValueError, match="--password-file needs --user"):
        zenoh_settings(password_file=str(pw))
    # TLS: the root CA alone, or with a client pair (mutual TLS); missing files and half pairs refused.
    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    assert zenoh_settings(tls_root_ca=str(ca))["transport"]["link"]["tls"] == {"root_ca_certificate": str(ca)}
    tls = zenoh_settings(tls_root_ca=str(ca), tls_cert=str(ca), tls_key=str(ca))["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["connect_certificate"] == tls["connect_private_key"] == str(ca)
    with pytest.raises(ValueError, match="both a client certificate and its key"):
        zenoh_settings(tls_cert=str(ca))
    with pytest.raises(ValueError, match="TLS root CA file not found"):
        zenoh_settings(tls_root_ca=str(tmp_path / "nope.pem"))
    # Flags: what every service and the CLI parse.
    import argparse

    from services.zenoh_conf import add_zenoh_args

    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    args = p.parse_args(["--user", "services", "--password-file", str(pw), "--tls-root-ca", str(ca)])
    s = zenoh_settings(args)
    assert s["transport"]["auth"]["usrpwd"]["user"] == "services"
    assert s["transport"]["link"]["tls"]["root_ca_certificate"] == str(ca)


def test_certs_command(tmp_path, capsys):
    out = tmp_path / "c"
    assert certs_main(["--out", str(out), "--ip", "127.0.0.1", "--ip", "10.1.2.3", "--dns", "router"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["ca.pem", "ca-key.pem", "router.pem", "router-key.pem", "client.pem", "client-key.pem"])
    assert (out / "router-key.pem").stat().st_mode & 0o077 == 0
    text = subprocess.run(["openssl", "x509", "-in", str(out / "router.pem"), "-noout", "-text"], capture_output=True,
                          text=True, check=True).stdout
    assert "CA:FALSE" in text and "IP Address:127.0.0.1" in text and "IP Address:10.1.2.3" in text
    assert "DNS:router" in text and "TLS Web Server Authentication" in text
    assert "TLS Web Client Authentication" in subprocess.run(
        ["openssl", "x509", "-in", str(out / "client.pem"), "-noout", "-text"], capture_output=True, text=True,
        check=True).stdout
    for leaf in ("router.pem", "client.pem"):
        subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"), str(out / leaf)], check=True,
                       capture_output=True)
    capsys.readouterr()
    assert certs_main(["--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert certs_main(["--out", str(out), "--force"]) == 0
    assert certs_main(["--out", str(tmp_path / "d"), "--ip", "router"]) == 2


# --------------------------------------------------------------------------
# `beamlock up --secure`: the whole stack on the secured router, each service logged in as itself


def test_up_secure_runs_the_stack_with_a_login_per_service_and_records_iq(tmp_path):
    from conftest import scenario_file

    scenario = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    logs = tmp_path / "logs"
    env = {k: v for k, v in os.environ.items() if k not in CRED_VARS}
    env.update(BEAMLOCK_SITE=SITE, BEAMLOCK_SESSIONS=str(tmp_path / "sessions"))
    out = (tmp_path / "up.log").open("w")
    up = subprocess.Popen([sys.executable, "-m", "beamlock", "up", "--secure", "--no-track", "--no-viewer",
                           "--workers", "1", "--port", str(port), "--scenario", str(scenario), "--log-dir", str(logs)],
                          cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: "all services alive" in (tmp_path / "up.log").read_text() or up.poll() is not None, 60,
                   "the secured stack")
        assert up.poll() is None, (tmp_path / "up.log").read_text()
        secrets_dir = logs / f"stack-{port}" / "secrets"
        pairs = dict(line.split(":", 1) for line in (secrets_dir / "passwords").read_text().splitlines())
        assert set(pairs) == set(ROLES)
        # Each service runs with its own login (its command line says so; the router's config is the generated one).
        children = subprocess.run(["pgrep", "-P", str(up.pid)], capture_output=True, text=True).stdout.split()
        argv = {c: Path(f"/proc/{c}/cmdline").read_text().replace("\0", " ") for c in children}
        for svc in ("sim", "mount", "sdr", "ephemeris", "agent", "trainer"):
            assert any(f"-m {svc}_svc" in a and f"--user {svc} " in a for a in argv.values()), (svc, argv)
        assert any("services.router" in a and "router-secure.json5" in a for a in argv.values()), argv
        # Without a login nothing opens; as the operator, a session with IQ recording runs to its end.
        assert _beamlock("status", "--connect", endpoint, "--site", SITE, **{"BEAMLOCK_USER": ""}).returncode == 2
        op = dict(BEAMLOCK_USER="operator", BEAMLOCK_PASSWORD_FILE=str(secrets_dir / "operator.password"))
        iq = tmp_path / "iq"
        r = subprocess.run([sys.executable, "-m", "beamlock", "track", "--connect", endpoint, "--scenario",
                            str(scenario), "--policy", "conscan", "--json", "--quiet", "--record-iq", str(iq)],
                           cwd=ROOT, env=dict(env, **op), capture_output=True, text=True, timeout=180)
        assert r.returncode == 0, r.stderr[-3000:]
        summary = json.loads(r.stdout)
        assert summary["phase"] == "DONE" and summary["steps"] > 30, summary
        data = list(iq.glob("*.sigmf-data"))
        assert len(data) == 1 and data[0].stat().st_size > 0 and data[0].with_suffix(".sigmf-meta").is_file()
        # A training job on the farm, each side with its own login: the board hands it to the worker, the
        # worker's progress reaches the board (its curve; before, only the trainer's login could publish
        # trainer/tm/progress and the curve stayed empty) and its model is registered.
        site = ["--connect", endpoint, "--site", SITE]
        r = subprocess.run([sys.executable, "-m", "beamlock", "train", "--remote", "--policy", "rl", "--timesteps",
                            "8192", "--eval-every", "4096", "--name", "sec-tiny", *site], cwd=ROOT,
                           env=dict(env, **op), capture_output=True, text=True, timeout=300)
        assert r.returncode == 0 and "registered" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
        jobs = json.loads(subprocess.run([sys.executable, "-m", "beamlock", "jobs", "--json", *site], cwd=ROOT,
                                         env=dict(env, **op), capture_output=True, text=True, timeout=60).stdout)
        assert jobs[0]["state"] == "done" and jobs[0]["curve"] and jobs[0]["curve"][-1]["median_mae_deg"] > 0, jobs
    finally:
        up.send_signal(subprocess.signal.SIGINT)
        up.wait(30)
        out.close()
