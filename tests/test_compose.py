"""compose.yaml, the Dockerfile and deploy/router.json5, checked without a Docker engine.

The static part reads the files; the live part runs what compose would run in
each container, on this machine: every service's `command:` (with the
environment variables interpolated as compose does, the router endpoint
pointing at a real router on a free loopback port and the site at the test
site) must bring the service up on the bus, and its `healthcheck:` must pass
while the service is there and fail once it is gone.  The router configuration
must load in zenoh and serve a service.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, SITE, wait_until
from services import router_acl
from services.launcher import free_port, port_open
from shared.protocol.subjects import SERVICE_PROCESSES

COMPOSE = ROOT / "compose.yaml"
DOCKERFILE = ROOT / "Dockerfile"
ROUTER_CONF = ROOT / "deploy" / "router.json5"

ZENOH_VERSION = "1.10.2"
# DESIGN.md section 7: the host roles and what runs on each (every service process of shared/protocol/subjects.py).
ROLES = {"sim": "sim", "mount": "dish", "sdr": "receiver", "ephemeris": "control", "agent": "control",
         "trainer": "control", "study": "control", "worker": "trainer", "viewer": "control"}
SERVICES = SERVICE_PROCESSES

HEALTH_TIMEOUT_S = 30.0


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


# --------------------------------------------------------------------------
# Compose-style interpolation

_REF = re.compile(r"\$(?:\{(?P<braced>[^}]*)\}|(?P<plain>[A-Za-z_]\w*)|(?P<dollar>\$))")
_BRACED = re.compile(r"^(?P<name>[A-Za-z_]\w*)(?:(?P<op>:-|-)(?P<default>.*))?$")


def interpolate(value, env: dict[str, str]):
    """Substitute ${VAR:-default} / ${VAR-default} / ${VAR} / $$ the way compose does.

    Every variable the file uses must have a default, so that the file works
    with an empty environment; a reference without one fails the test.
    """
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m.group("dollar"):
            return "$"
        ref = m.group("braced") if m.group("braced") is not None else m.group("plain")
        b = _BRACED.match(ref)
        assert b, f"unsupported interpolation ${{{ref}}} in compose.yaml"
        name, op, default = b.group("name"), b.group("op"), b.group("default")
        assert op is not None, f"${{{name}}} in compose.yaml has no default"
        if name in env and (env[name] or op == "-"):
            return env[name]
        return default

    return _REF.sub(sub, value)


def test_interpolate_helper():
    assert interpolate("${A:-x}/${B-y}/$$", {}) == "x/y/$"
    assert interpolate("${A:-x}", {"A": ""}) == "x"
    assert interpolate("${A-x}", {"A": ""}) == ""
    assert interpolate(["${A:-tcp/router:7447}"], {"A": "tcp/127.0.0.1:1"}) == ["tcp/127.0.0.1:1"]


def _variables(value) -> set[str]:
    if isinstance(value, list):
        return set().union(*map(_variables, value)) if value else set()
    if isinstance(value, dict):
        return set().union(*map(_variables, value.values())) if value else set()
    if not isinstance(value, str):
        return set()
    names = set()
    for m in _REF.finditer(value):
        if not m.group("dollar"):
            ref = m.group("braced") if m.group("braced") is not None else m.group("plain")
            names.add(_BRACED.match(ref).group("name"))
    return names


# --------------------------------------------------------------------------
# Static checks


def test_every_variable_has_a_default(compose):
    names = _variables(compose)
    assert {"BEAMLOCK_ROUTER", "BEAMLOCK_SITE"} <= names
    interpolate(compose, {})  # asserts a default on each reference


def test_router_is_the_official_zenoh_image_pinned(compose):
    router = compose["services"]["router"]
    assert router["image"] == f"eclipse/zenoh:{ZENOH_VERSION}"
    assert router.get("restart") == "unless-stopped"
    # The config file is mounted and the command points zenohd at it.
    mounts = [v.split(":") for v in router["volumes"]]
    conf = [m for m in mounts if m[0] == "./deploy/router.json5"]
    assert conf, router["volumes"]
    container_path = conf[0][1]
    assert "ro" in conf[0][2:]
    cmd = router["command"]
    assert container_path in cmd and cmd[cmd.index(container_path) - 1] in ("-c", "--config"), cmd
    ports = [str(p) for p in router["ports"]]
    assert any(p.split("/")[0].endswith(":7447") for p in interpolate(ports, {})), ports


def test_beamlock_services_share_one_image(compose):
    services = compose["services"]
    assert set(services) == {"router", *SERVICES}
    images = {(services[s].get("image"), json.dumps(services[s].get("build"), sort_keys=True)) for s in SERVICES}
    assert len(images) == 1, images
    image, build = images.pop()
    build = json.loads(build)
    assert image and build, "each service must build the image from the Dockerfile and tag it"
    context = ROOT / build.get("context", ".")
    assert context.resolve() == ROOT
    assert (context / build.get("dockerfile", "Dockerfile")).resolve() == DOCKERFILE


@pytest.mark.parametrize("service", SERVICES)
def test_service_definition(compose, service):
    svc = compose["services"][service]
    assert svc.get("restart") == "unless-stopped"
    deps = svc.get("depends_on")
    assert deps and "router" in deps, deps
    module = {"worker": "trainer_svc.worker", "study": "trainer_svc.study"}.get(service, f"{service}_svc")
    assert svc["command"][:7] == ["python", "-m", module, "--connect", "${BEAMLOCK_ROUTER:-tcp/router:7447}",
                                  "--site", "${BEAMLOCK_SITE:-kmitl}"]
    if service == "study":  # every address of its container, on the port compose publishes; its db in a volume
        assert svc["command"][7:] == ["--host", "${BEAMLOCK_STUDY_HOST:-0.0.0.0}", "--port", "${BEAMLOCK_STUDY_PORT:-13000}",
                                      "--db", "${BEAMLOCK_STUDY_DB:-/app/runs/tune/studies.db}"]
        assert svc["ports"] == ["${BEAMLOCK_STUDY_PORT:-13000}:${BEAMLOCK_STUDY_PORT:-13000}/tcp"]
        assert svc["volumes"] == ["runs:/app/runs"]
    elif service == "worker":  # CPU unless the host says cuda; its runs in a volume
        assert svc["command"][7:] == ["--device", "${BEAMLOCK_WORKER_DEVICE:-cpu}", "--runs", "/app/runs"]
        assert svc["volumes"] == ["runs:/app/runs"]
    elif service == "viewer":  # its page binds every address of its container, on the port compose publishes
        assert svc["command"][7:] == ["--host", "${BEAMLOCK_VIEWER_HOST:-0.0.0.0}", "--http-port",
                                      "${BEAMLOCK_VIEWER_PORT:-8080}"]
        assert svc["ports"] == ["${BEAMLOCK_VIEWER_PORT:-8080}:${BEAMLOCK_VIEWER_PORT:-8080}/tcp"]
    elif service == "trainer":  # the models its jobs register in a volume the image made its own
        assert svc["command"][7:] == ["--models", "/app/registry"]
        assert svc["volumes"] == ["models:/app/registry"]
        assert "/app/registry" in DOCKERFILE.read_text()
    else:
        assert len(svc["command"]) == 7
    test = svc["healthcheck"]["test"]
    assert test[0] == "CMD" and test[1] == "python", test
    for key in ("interval", "timeout", "retries"):
        assert key in svc["healthcheck"], key


def test_profiles_follow_the_host_roles(compose):
    services = compose["services"]

    def enabled(*profiles):
        return {name for name, s in services.items() if not s.get("profiles") or set(s["profiles"]) & set(profiles)}

    assert set(ROLES) == set(SERVICES), "a service process without a host role, or a role for no service"
    for service, role in ROLES.items():
        assert set(services[service]["profiles"]) == {role, "all"}, (service, services[service]["profiles"])
    everything = set(services)
    assert enabled("all") == everything
    assert enabled("sim", "dish", "receiver", "control", "trainer") == everything
    assert enabled("trainer") == {"worker"}
    assert enabled("dish") == {"mount"}
    assert enabled("receiver") == {"sdr"}
    assert enabled("control") == {"router", "agent", "ephemeris", "trainer", "study", "viewer"}
    assert enabled("router") == {"router"}
    # Where the router is not enabled (a dish or receiver host) the dependency must not be required.
    for service in SERVICES:
        dep = services[service]["depends_on"]
        if "router" not in enabled(ROLES[service]):
            assert isinstance(dep, dict) and dep["router"].get("required") is False, (service, dep)


def test_dockerfile():
    text = DOCKERFILE.read_text()
    lines = [ln.strip() for ln in re.sub(r"\\\n", " ", text).splitlines() if ln.strip() and not ln.strip().startswith("#")]
    instr = [(ln.split(None, 1)[0].upper(), ln.split(None, 1)[1] if " " in ln else "") for ln in lines]
    froms = [a for i, a in instr if i == "FROM"]
    args = dict(a.split("=", 1) for i, a in instr if i == "ARG" and "=" in a)
    # One base, python:3.11-slim unless a build names another (podman without a registry: Debian's own).
    assert froms == ["${BASE_IMAGE}"] and args["BASE_IMAGE"] == "python:3.11-slim", (froms, args)
    assert args["PIP_FIND_LINKS"] == '""' and args["PIP_EXTRA_INDEX_URL"] == '""'
    assert text.index("ARG BASE_IMAGE") < text.index("FROM ${BASE_IMAGE}") < text.index("ARG PIP_FIND_LINKS")
    # compose's commands start with "python": an ENTRYPOINT would prefix them.
    assert not [a for i, a in instr if i == "ENTRYPOINT"]
    users = [a for i, a in instr if i == "USER"]
    assert users and users[-1] not in ("root", "0"), users
    assert [a for i, a in instr if i == "WORKDIR"][-1] == "/app"
    assert any(i == "RUN" and "pip install" in a and "-e ." in a for i, a in instr)
    # Every package of pyproject.toml and the data shared/paths.py expects next to the code are copied.
    copied = {a.split()[0].rstrip("/") for i, a in instr if i == "COPY"}
    copied |= {src.rstrip("/") for i, a in instr if i == "COPY" for src in a.split()[:-1]}
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    for pattern in include:
        pkg = pattern.rstrip("*")
        assert (ROOT / pkg).is_dir() and (pkg in copied or "." in copied), f"{pkg}/ is not copied into the image"
    assert "scenarios" in copied or "." in copied
    assert "pyproject.toml" in copied and "README.md" in copied


def _router_conf_json(key: str):
    import zenoh

    return json.loads(zenoh.Config.from_file(str(ROUTER_CONF)).get_json(key))


def test_router_config_loads():
    assert _router_conf_json("mode") == "router"
    assert _router_conf_json("listen/endpoints") == ["tcp/[::]:7447"]
    assert _router_conf_json("scouting/multicast/enabled") is False


# --------------------------------------------------------------------------
# Live checks: what each container runs, run here against a real router


def _container_env(compose, service: str, endpoint: str) -> dict[str, str]:
    env = {"BEAMLOCK_ROUTER": endpoint, "BEAMLOCK_SITE": SITE}
    return {k: str(v) for k, v in interpolate(compose["services"][service].get("environment", {}), env).items()}


def _argv(compose, service: str, what: str, endpoint: str, tmp_path=None) -> list[str]:
    """The service's command or health check, interpolated, with this Python for `python`."""
    raw = compose["services"][service]["command"] if what == "command" else compose["services"][service]["healthcheck"]["test"][1:]
    # Here the viewer's page and the study server bind loopback on free ports instead of every address
    # on 8080 and 13000, and the study keeps its studies under tmp_path, not in /app.
    argv = interpolate(raw, {"BEAMLOCK_ROUTER": endpoint, "BEAMLOCK_SITE": SITE, "BEAMLOCK_VIEWER_HOST": "127.0.0.1",
                             "BEAMLOCK_VIEWER_PORT": str(free_port()), "BEAMLOCK_STUDY_HOST": "127.0.0.1",
                             "BEAMLOCK_STUDY_PORT": str(free_port()),
                             "BEAMLOCK_STUDY_DB": str((tmp_path or Path("/nonexistent")) / "studies.db")})
    assert argv[0] == "python", argv
    return [sys.executable, *argv[1:]]


def _health(argv: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=ROOT, env=dict(os.environ, **env), capture_output=True, text=True,
                          timeout=HEALTH_TIMEOUT_S)


@pytest.mark.e2e
@pytest.mark.parametrize("service", SERVICES)
def test_service_starts_connects_and_is_healthy(compose, bench, monkeypatch, service, tmp_path):
    endpoint = bench.router()
    env = _container_env(compose, service, endpoint)
    for k, v in env.items():
        monkeypatch.setenv(k, v)  # the container's environment, inherited by the process spawned below
    proc = bench.spawn(service, _argv(compose, service, "command", endpoint, tmp_path))
    bench.wait_alive(service, proc=proc)

    health = _argv(compose, service, "healthcheck", endpoint)
    ok = _health(health, env)
    assert ok.returncode == 0, f"health check failed with the service up:\n{ok.stdout}{ok.stderr}\n{proc.output()}"

    assert proc.stop() == 0, f"{service} did not shut down cleanly on SIGTERM:\n{proc.output()}"
    gone = _health(health, env)
    assert gone.returncode != 0, f"health check passed with {service} stopped:\n{gone.stdout}{gone.stderr}"
    assert f"no {service} liveliness token" in gone.stderr


@pytest.mark.e2e
def test_health_check_fails_without_a_router(compose):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    r = _health(_argv(compose, "mount", "healthcheck", endpoint), _container_env(compose, "mount", endpoint))
    assert r.returncode != 0 and "unhealthy" in r.stderr, r.stderr
    assert time.monotonic() - t0 < HEALTH_TIMEOUT_S


@pytest.mark.e2e
def test_router_config_serves_a_service(compose, bench):
    """A router started from deploy/router.json5 (listen moved to a free loopback port) serves a service."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = bench.spawn("router-json5", [sys.executable, "-m", "services.router", "--zenoh-config", str(ROUTER_CONF),
                                          "--listen", endpoint])
    wait_until(lambda: port_open("127.0.0.1", port) or router.popen.poll() is not None, 20, "the router")
    assert router.popen.poll() is None, router.output()
    bench.endpoint = endpoint
    proc = bench.spawn("ephemeris", _argv(compose, "ephemeris", "command", endpoint))
    bench.wait_alive("ephemeris", proc=proc)


# --------------------------------------------------------------------------
# The secured routers (deploy/router-secure.json5, router-tls.json5, router-mtls.json5), their example
# credentials and deploy/compose.secure.yaml, checked without a router (tests/test_secure_e2e.py runs them)

SECURE_CONFS = {f.name: f.path for f in router_acl.FILES}
SECURE_OVERRIDE = ROOT / "deploy" / "compose.secure.yaml"
ACL_ROLES = router_acl.ROLES


def _conf_json(path, key: str):
    import zenoh

    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


@pytest.fixture(scope="module")
def acl() -> dict:
    return _conf_json(SECURE_CONFS["router-secure"], "access_control")


def test_secured_router_configs_are_generated_from_the_subject_registry():
    """The three files are services/router_acl.py's output for shared/protocol/subjects.py, to the byte; zenoh reads
    back the access control it built (so the JSON5 it writes says what it means)."""
    assert set(SECURE_CONFS) == {"router-secure", "router-tls", "router-mtls"}
    for f in router_acl.FILES:
        text = f.path.read_text(encoding="utf-8")
        assert text == router_acl.render(f), f"{f.path.name} is out of date: run `{router_acl.COMMAND}`"
        assert text.startswith(f"// GENERATED by `{router_acl.COMMAND}`")
    assert router_acl.main(["--check"]) == 0
    loaded = _conf_json(SECURE_CONFS["router-secure"], "access_control")
    assert _without_nulls(loaded) == router_acl.access_control()


def _without_nulls(value):
    """A config as zenoh gives it back, without the null fields it adds (interfaces, zids, ...)."""
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def test_the_generator_refuses_a_registry_it_cannot_cover(monkeypatch):
    """A telemetry key outside the readers' pattern, or a request in ASKS the registry does not declare, stops
    the generator with a message naming it (and --check says so with exit status 2)."""
    from shared.protocol.messages import MountState
    from shared.protocol.subjects import SUBJECTS, Subject

    odd = Subject("sim/hw/mount/leak", "telemetry", payload=(MountState,), owner="sim", used_by="x", rate="x")
    with pytest.raises(router_acl.AclError, match="sim/hw/mount/leak: .* is not under beamlock/\\*/\\*/tm/\\*"):
        router_acl.access_control((*SUBJECTS, odd))
    monkeypatch.setitem(router_acl.ASKS, "agent", ("mount/cmd/warp",))
    with pytest.raises(router_acl.AclError, match="mount/cmd/warp"):
        router_acl.access_control()
    assert router_acl.main(["--check"]) == 2
    monkeypatch.setitem(router_acl.ASKS, "agent", ("mount/tm/state",))
    with pytest.raises(router_acl.AclError, match="not a request"):
        router_acl.access_control()


def test_secured_router_configs_load_and_share_one_access_control(acl):
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    # Only allows: zenoh 1.10 let an allow win over a matching deny, so nothing may rely on precedence.
    assert {r["permission"] for r in acl["rules"]} == {"allow"}
    rule_ids = [r["id"] for r in acl["rules"]]
    assert len(set(rule_ids)) == len(rule_ids)
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert set(subjects) == set(ACL_ROLES)
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(rule_ids) and set(policy["subjects"]) <= set(subjects), policy
    assert {r for p in acl["policies"] for r in p["rules"]} == set(rule_ids), "a rule no policy uses"
    for name, path in SECURE_CONFS.items():
        assert _conf_json(path, "mode") == "router"
        assert _conf_json(path, "scouting/multicast/enabled") is False
        assert _conf_json(path, "access_control") == acl, f"{name}: its access control is not the others'"
        assert _conf_json(path, "transport/auth/usrpwd/dictionary_file") == "/etc/zenoh/beamlock/passwords"
    assert _conf_json(SECURE_CONFS["router-secure"], "listen/endpoints") == ["tcp/[::]:7447"]
    # Every router bounds its messages and shares no memory with its clients (docs/SECURITY.md section 10).
    from services.zenoh_conf import MAX_MESSAGE_BYTES

    for path in (*SECURE_CONFS.values(), ROOT / "deploy" / "router.json5"):
        assert _conf_json(path, "transport/shared_memory/enabled") is False, path
        assert _conf_json(path, "transport/link/rx/max_message_size") == MAX_MESSAGE_BYTES, path
    for name, mtls in (("router-tls", False), ("router-mtls", True)):
        path = SECURE_CONFS[name]
        assert _conf_json(path, "listen/endpoints") == ["tls/[::]:7447"]
        assert _conf_json(path, "transport/link/tls/enable_mtls") is mtls
        for key, file in (("listen_certificate", "router.pem"), ("listen_private_key", "router-key.pem"),
                          ("root_ca_certificate", "ca.pem")):
            assert _conf_json(path, f"transport/link/tls/{key}") == f"/etc/zenoh/beamlock/certs/{file}"


def test_example_credentials(acl):
    ex = ROOT / "deploy" / "secrets.example"
    lines = (ex / "passwords").read_text().splitlines()
    # zenoh reads user:password lines and refuses a dictionary with anything else (a comment line too).
    pairs = dict(line.split(":", 1) for line in lines if line)
    assert all(":" in line for line in lines if line)
    assert set(pairs) == set(ACL_ROLES) == {u for s in acl["subjects"] for u in s["usernames"]}
    assert all("example" in p and "change-me" in p for p in pairs.values())
    for role in ACL_ROLES:
        assert (ex / f"{role}.password").read_text().splitlines() == [pairs[role]], role


def test_beamlock_passwords_makes_every_login_and_overwrites_nothing(tmp_path, capsys):
    from beamlock.passwords import main

    out = tmp_path / "secrets"
    assert main(["--out", str(out)]) == 0
    pairs = dict(line.split(":", 1) for line in (out / "passwords").read_text().splitlines())
    assert set(pairs) == set(ACL_ROLES)
    assert len(set(pairs.values())) == len(pairs) and all(len(p) >= 32 for p in pairs.values())
    for role, pw in pairs.items():
        f = out / f"{role}.password"
        assert f.read_text() == pw + "\n" and f.stat().st_mode & 0o777 == 0o600
    assert (out / "passwords").stat().st_mode & 0o777 == 0o600 and out.stat().st_mode & 0o777 == 0o700
    before = (out / "passwords").read_text()
    assert main(["--out", str(out)]) == 2
    assert "already there" in capsys.readouterr().err and (out / "passwords").read_text() == before
    assert main(["--out", str(out), "--force"]) == 0 and (out / "passwords").read_text() != before


def _allowed(acl: dict, role: str, message: str, flow: str, key: str) -> bool:
    """Whether the ACL lets `role` send (flow ingress) or receive (egress) `message` on the concrete `key`
    (for a concrete key, being included in a rule's key expression is intersecting it)."""
    from shared.protocol.keys import intersects

    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if role not in policy["subjects"]:
            continue
        for rid in policy["rules"]:
            r = rules[rid]
            if message in r["messages"] and flow in r["flows"] and any(intersects(key, k) for k in r["key_exprs"]):
                return True
    return False


def test_every_subject_has_the_rules_its_owner_and_readers_need(acl):
    """Each key of shared/protocol/subjects.py: its owner's login may publish, serve or declare it, the operator may use
    it, and an observer may read telemetry, state and liveliness.  A new key without rules fails here."""
    from shared.protocol import keys as keymod
    from shared.protocol.subjects import SERVICE_PROCESSES, SUBJECTS

    def owner_roles(service: str, key: str) -> tuple[str, ...]:
        if key.endswith("/trainer/tm/progress"):
            return ("trainer", "worker", "operator")  # the board's key; a worker's jobs, `beamlock train`/`tune`
        return (service,)

    problems = []

    def need(role, message, flow, key):
        if not _allowed(acl, role, message, flow, key):
            problems.append(f"{role} may not {message} ({flow}) on {key}")

    for s in SUBJECTS:
        for key in s.examples():
            service = key.split("/")[3] if s.direction == "liveliness" else key.split("/")[2]
            roles = owner_roles(service, key)
            role = roles[0]
            if s.direction == "telemetry":
                for role in roles:
                    need(role, "put", "ingress", key)
                    need(role, "declare_subscriber", "egress", key)  # else its session drops what it publishes
                for reader in ACL_ROLES:
                    need(reader, "declare_subscriber", "ingress", key)
                    need(reader, "put", "egress", key)
            elif s.is_request:
                # A command is sent signed by/<login>: the operator's, and (served) anyone's.
                asked = keymod.signed(key, "operator") if s.kind == "cmd" else key
                for message, flow in (("declare_queryable", "ingress"), ("query", "egress"), ("reply", "ingress")):
                    need(role, message, flow, asked)
                need("operator", "query", "ingress", asked)
                need("operator", "reply", "egress", asked)
                if s.direction == "query" and key.endswith("/state"):
                    need("observer", "query", "ingress", key)
                    need("observer", "reply", "egress", key)
            else:
                need(role, "liveliness_token", "ingress", key)
                need("observer", "liveliness_token", "egress", key)
            # A request the registry says the agent sends (its `used_by` starts with the agent): the agent may.
            if s.is_request and s.used_by.startswith("agent"):
                asked = keymod.signed(key, "agent") if s.kind == "cmd" else key
                need("agent", "query", "ingress", asked)
                need("agent", "reply", "egress", asked)
    assert not problems, "\n".join(problems)

    # What each login may do with another's keys: nothing.  No service but the owner serves, publishes or
    # declares a token on a key, and the requests a service sends are those router_acl.ASKS gives it.
    k = "beamlock/kmitl"
    for s in SUBJECTS:
        for key in s.examples():
            owner = key.split("/")[3] if s.direction == "liveliness" else key.split("/")[2]
            for role in SERVICE_PROCESSES:
                if role == owner:
                    continue
                if s.direction == "telemetry":
                    also = s.key in router_acl.ALSO_PUBLISHES.get(role, ())
                    assert _allowed(acl, role, "put", "ingress", key) == also, (role, key)
                elif s.direction == "liveliness":
                    assert not _allowed(acl, role, "liveliness_token", "ingress", key), (role, key)
                else:
                    asked = keymod.signed(key, role) if s.kind == "cmd" else key
                    assert not _allowed(acl, role, "declare_queryable", "ingress", asked), (role, key)
                    assert not _allowed(acl, role, "reply", "ingress", asked), (role, key)
                    listed = s.key in router_acl.ASKS.get(role, ())
                    is_state = s.direction == "query" and key.endswith("/state")
                    assert _allowed(acl, role, "query", "ingress", asked) == (listed or is_state), (role, key)
    # A command signed with another login is nobody's to send: not the operator's as the agent, not the agent's
    # as the operator; and an unsigned one is no one's.
    for role in ACL_ROLES:
        for verb in ("goto", "stop", "stow", "home", "heartbeat"):
            cmd = f"{k}/mount/cmd/{verb}"
            assert not _allowed(acl, role, "query", "ingress", cmd), (role, verb)
            for other in ACL_ROLES:
                if other != role:
                    assert not _allowed(acl, role, "query", "ingress", f"{cmd}/by/{other}"), (role, other, verb)
    # Only the sim and the mount move the simulated dish; only the sdr reads its IQ (and the operator, everything).
    for verb in ("goto", "stop", "home", "read"):
        assert {r for r in ACL_ROLES if _allowed(acl, r, "query", "ingress", f"{k}/sim/hw/mount/{verb}")} \
            == {"operator", "mount"}, verb
    assert {r for r in ACL_ROLES if _allowed(acl, r, "query", "ingress", f"{k}/sim/hw/sdr/iq")} == {"operator", "sdr"}
    # The board hands jobs to workers, and workers report to the board; submitting and cancelling are the
    # operator's.
    for key, role in ((f"{k}/worker/at/w1/run", "trainer"), (f"{k}/worker/at/w1/cancel", "trainer"),
                      (f"{k}/worker/at/w1/state", "trainer"), (f"{k}/trainer/cmd/checkpoint/by/worker", "worker"),
                      (f"{k}/trainer/cmd/job_end/by/worker", "worker")):
        assert _allowed(acl, role, "query", "ingress", key) and _allowed(acl, role, "reply", "egress", key)
    for role in ACL_ROLES:
        for verb in ("submit", "cancel"):
            assert _allowed(acl, role, "query", "ingress", f"{k}/trainer/cmd/{verb}/by/{role}") == (role == "operator")
    # The agent records IQ on the secured router.
    assert _allowed(acl, "agent", "query", "ingress", f"{k}/sdr/cmd/record/by/agent")
    assert not any(_allowed(acl, "observer", m, "ingress", f"{k}/mount/tm/state")
                   for m in ("put", "delete", "declare_queryable", "liveliness_token"))


def test_every_rule_of_the_access_control_names_keys_of_the_registry(acl):
    """No rule allows a key the registry does not have: each key expression of each rule meets a key of
    shared/protocol/subjects.py (a command's with a signature), and only the operator's and the declarations'
    rules (no data) span beamlock/**."""
    from shared.protocol import keys as keymod
    from shared.protocol.subjects import SUBJECTS

    examples = []
    for s in SUBJECTS:
        for key in s.examples():
            examples += [keymod.signed(key, r) for r in ACL_ROLES] if s.kind == "cmd" else [key]
    for rule in acl["rules"]:
        for k in rule["key_exprs"]:
            if k == "beamlock/**":
                assert rule["id"] in ("operator-in", "operator-out", "declarations-out"), rule["id"]
                continue
            assert any(keymod.intersects(k, e) for e in examples), (rule["id"], k)
    # And a command's rule for a login allows it signed as that login alone.
    for rule in acl["rules"]:
        for k in rule["key_exprs"]:
            if "/cmd/" in k and rule["flows"] == ["ingress"] and rule["messages"] == ["query"]:
                login = rule["id"].removesuffix("-ask-in").removesuffix("-ask")
                assert k.endswith(f"/by/{login}"), (rule["id"], k)


def test_compose_secure_override(compose):
    override = yaml.safe_load(SECURE_OVERRIDE.read_text())
    interpolate(override, {})  # every variable has a default
    assert set(override["services"]) == set(compose["services"]), "every service gets a login, the router its config"
    # The router's configuration replaces compose.yaml's at the same path in the container (compose merges
    # volumes by target), and what it reads is mounted where the configurations look for it.
    base_target = next(v.split(":")[1] for v in compose["services"]["router"]["volumes"]
                       if v.startswith("./deploy/router.json5:"))
    mounts = {v.split(":")[1]: v.split(":")[0] for v in interpolate(override["services"]["router"]["volumes"], {})}
    assert mounts[base_target] == "./deploy/router-secure.json5"
    assert mounts["/etc/zenoh/beamlock/passwords"] == "./deploy/secrets.example/passwords"
    assert "/etc/zenoh/beamlock/certs" in mounts
    for source in (mounts[base_target], mounts["/etc/zenoh/beamlock/passwords"]):
        assert (ROOT / source).is_file(), source
    # BEAMLOCK_ROUTER_CONFIG picks the configuration.
    tls = {v.split(":")[1]: v.split(":")[0] for v in interpolate(
        override["services"]["router"]["volumes"], {"BEAMLOCK_ROUTER_CONFIG": "./deploy/router-tls.json5"})}
    assert tls[base_target] == "./deploy/router-tls.json5"
    # Each service logs in as itself: a user, and its own secret mounted where compose.yaml's
    # BEAMLOCK_PASSWORD_FILE points, from the example logins (or $BEAMLOCK_SECRETS).
    base_env = interpolate(compose["x-beamlock"]["environment"], {})
    assert base_env["BEAMLOCK_USER"] == "" and base_env["BEAMLOCK_PASSWORD_FILE"] == "/run/secrets/beamlock_password"
    users, files = {}, {}
    for service in SERVICES:
        svc = interpolate(override["services"][service], {})
        users[service] = svc["environment"]["BEAMLOCK_USER"]
        assert [s["target"] for s in svc["secrets"]] == ["beamlock_password"], service
        files[service] = interpolate(override["secrets"][svc["secrets"][0]["source"]]["file"], {})
        assert (ROOT / files[service]).is_file(), files[service]
    assert users == {s: s for s in SERVICES}
    assert files == {s: f"./deploy/secrets.example/{s}.password" for s in SERVICES}
    viewer = interpolate(override, {"BEAMLOCK_VIEWER_USER": "operator", "BEAMLOCK_SECRETS": "./mine"})
    assert viewer["services"]["viewer"]["environment"]["BEAMLOCK_USER"] == "operator"
    assert viewer["secrets"]["beamlock_viewer_password"]["file"] == "./mine/operator.password"
    assert "./mine/passwords:/etc/zenoh/beamlock/passwords:ro" in viewer["services"]["router"]["volumes"]


def test_the_local_router_override_runs_the_projects_router_on_the_same_config(compose):
    """deploy/compose.local-router.yaml (podman, no registry): the router from the project's image, reading
    whichever configuration compose.yaml (or deploy/compose.secure.yaml) mounts at /etc/zenoh/router.json5."""
    override = interpolate(yaml.safe_load((ROOT / "deploy" / "compose.local-router.yaml").read_text()), {})
    router = override["services"]["router"]
    assert set(override["services"]) == {"router"}
    assert router["image"] == interpolate(compose["x-beamlock"]["image"], {}) == "beamlock:latest"
    assert router["command"][:3] == ["python", "-m", "services.router"]
    conf = router["command"][router["command"].index("--zenoh-config") + 1]
    mounted = [v.split(":")[1] for v in compose["services"]["router"]["volumes"]]
    assert conf == "/etc/zenoh/router.json5" and conf in mounted
    secure = yaml.safe_load(SECURE_OVERRIDE.read_text())["services"]["router"]["volumes"]
    assert any(v.split(":")[1] == conf for v in interpolate(secure, {}))
    assert "tcp/0.0.0.0:7447" in router["command"] and compose["services"]["router"]["ports"][0].endswith(":7447/tcp")
