"""What the CLI does on the bus: find live services, run a tracking session, watch keys."""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass

from services.bus import Bus, BusError, Worker
from services.runtime import new_id, open_session
from shared import keys as keymod
from shared.messages import AGENT_ENDED, AgentStart, AgentStatus, Command, Reply, ServiceState, SimLoad
from shared.config import to_dict
from shared.scenario import Scenario
from shared.schema import SchemaError, decode_raw, to_jsonable


class ClientError(RuntimeError):
    """Something the user can fix: says what and how."""


def connect(endpoint: str, timeout_ms: int = 3000):
    try:
        return open_session(mode="client", connect=[endpoint], wait_for_router=False)
    except Exception as exc:
        raise ClientError(f"no zenoh router at {endpoint} ({exc}); start one with `beamlock up`") from None


@dataclass
class Alive:
    service: str
    instance: str
    key: str


def live_services(session, site: str, wait_s: float = 1.0, need: tuple[str, ...] = ()) -> dict[str, list[Alive]]:
    """Liveliness tokens seen within wait_s (returns early once every service in `need` is seen)."""
    found: dict[str, list[Alive]] = {}
    lock = threading.Lock()
    done = threading.Event()

    def on_token(sample) -> None:
        import zenoh

        try:
            p = keymod.parse(str(sample.key_expr))
        except keymod.KeyError_:
            return
        with lock:
            lst = found.setdefault(p.service, [])
            if sample.kind == zenoh.SampleKind.DELETE:
                found[p.service] = [a for a in lst if a.instance != p.name]
            elif all(a.instance != p.name for a in lst):
                lst.append(Alive(p.service, p.name, str(sample.key_expr)))
            if need and all(found.get(s) for s in need):
                done.set()

    sub = session.liveliness().declare_subscriber(keymod.Keys(site).alive_all(), on_token, history=True)
    done.wait(wait_s)
    sub.undeclare()
    with lock:
        return {k: list(v) for k, v in found.items() if v}


def service_states(session, site: str, timeout: float = 2.0) -> list[ServiceState]:
    out = []
    for r in session.get(keymod.Keys(site).state_all(), timeout=timeout):
        if r.ok is None:
            continue
        try:
            from shared.schema import decode

            _, msg = decode(r.ok.payload.to_bytes())
        except SchemaError:
            continue
        if isinstance(msg, ServiceState):
            out.append(msg)
    return sorted(out, key=lambda s: s.service)


def viewer_url(session, site: str, timeout_s: float = 10.0) -> str:
    """The page address the viewer reports in its state."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for st in service_states(session, site):
            if st.service == "viewer" and st.state.get("url"):
                return st.state["url"]
        time.sleep(0.2)
    raise ClientError(f"the viewer did not report its address within {timeout_s:g} s")


def format_status_line(st: AgentStatus, utc_offset_h: float) -> str:
    t = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(st.t + utc_offset_h * 3600))
    err = f"{st.error_deg:.4f} deg" if st.error_deg is not None else "-"
    snr = f"{st.snr_db:5.1f} dB" if st.snr_db is not None else "-"
    sign = "+" if utc_offset_h >= 0 else "-"
    return f"{t} UTC{sign}{abs(utc_offset_h):g}  {st.phase:<8} step {st.step:>5}  error {err:>12}  SNR {snr}"


def check_stack_config(bus: Bus, scenario: Scenario) -> None:
    """Refuse a scenario whose [site], [mount] or [receiver] differ from what the running mount and
    SDR were started with: a run must be what its scenario file says."""
    keys = bus.keys
    wanted = {("mount", "mount"): scenario.config.mount, ("mount", "site"): scenario.config.site,
              ("sdr", "receiver"): scenario.config.receiver}
    problems = []
    for (service, section), cfg in wanted.items():
        try:
            st = bus.request(keys.state(service), timeout=10.0)
        except BusError as exc:
            raise ClientError(f"{service}: {exc}") from None
        have = st.state.get(section, {}) if isinstance(st, ServiceState) else {}
        diff = [f"{k} = {have.get(k)!r} (scenario: {v!r})" for k, v in to_dict(cfg).items() if have.get(k) != v]
        if diff:
            problems.append(f"[{section}] of the running {service}: " + ", ".join(diff))
    if problems:
        raise ClientError("the running stack is configured differently from the scenario; restart it with "
                          "`beamlock up --config SCENARIO` or let `beamlock track` start its own:\n  "
                          + "\n  ".join(problems))


def start_track(bus: Bus, scenario: Scenario, policy: str, seed: int, session_id: str, model: str = "") -> None:
    """Check the scenario against the running stack, then start its session (start_checked)."""
    check_stack_config(bus, scenario)
    start_checked(bus, scenario, policy, seed, session_id, model)


def start_checked(bus: Bus, scenario: Scenario, policy: str, seed: int, session_id: str, model: str = "") -> None:
    """Load a scenario already checked against the stack into the simulator, resync the mount,
    and start the agent's session."""
    keys = bus.keys
    raw = scenario.to_dict()
    for what, key, msg in (
        ("sdr", keys.cmd("sdr", "reset"), Command(commander=bus.src, reason="new session")),
        ("simulator", keys.cmd("sim", "load"), SimLoad(scenario=raw, seed=seed)),
        ("mount", keys.cmd("mount", "stop"), Command(commander=bus.src, reason="new session")),
        ("agent", keys.cmd("agent", "start"), AgentStart(scenario=raw, policy=policy, seed=seed,
                                                          session_id=session_id, model=model)),
    ):
        try:
            reply = bus.request(key, msg, timeout=30.0)
        except BusError as exc:
            raise ClientError(f"{what}: {exc}") from None
        if not isinstance(reply, Reply) or not reply.accepted:
            raise ClientError(f"{what} refused: {getattr(reply, 'reason', reply)}")


def run_track(session, scenario: Scenario, policy: str, seed: int, *, show_status: bool = True,
              timeout_s: float = 3600.0, model: str = "") -> dict:
    """Load the scenario into the simulator, start the agent, follow its status, return the summary."""
    site = scenario.config.site
    keys = keymod.Keys(site.name)
    bus = Bus(session, keys, "cli", f"track-{new_id()[:6]}")
    worker = Worker("cli-status")
    final: dict = {}
    done = threading.Event()
    sid = f"{scenario.name}-{policy}-{seed}-{new_id()[:6]}"
    tty = show_status and sys.stderr.isatty()
    last_print = [0.0]

    def on_status(key, env, st: AgentStatus) -> None:
        if st.session_id != sid:
            return
        if show_status:
            now = time.monotonic()
            if tty or now - last_print[0] > 5.0 or st.phase in AGENT_ENDED:
                last_print[0] = now
                line = format_status_line(st, site.utc_offset_hours)
                print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
        if st.phase in AGENT_ENDED:
            final.update(st.summary or {"phase": st.phase, "message": st.message})
            done.set()

    bus.subscribe(keys.tm("agent", "status"), on_status, worker, AgentStatus)
    wall0 = time.perf_counter()
    try:
        start_track(bus, scenario, policy, seed, sid, model)
        if not done.wait(timeout_s):
            raise ClientError(f"the session did not finish within {timeout_s:g} s")
    except KeyboardInterrupt:
        try:
            bus.request(keys.cmd("agent", "stop"), Command(commander=bus.src, reason="Ctrl-C"), timeout=5.0)
        except BusError:
            pass
        raise
    finally:
        if tty:
            print(file=sys.stderr)
        bus.close()
        worker.close()
    final["wall_s"] = time.perf_counter() - wall0
    return final


def echo(session, keyexpr: str, count: int = 0, out=sys.stdout, stop: threading.Event | None = None) -> int:
    """Print each sample on keyexpr as one JSON line; returns how many were printed."""
    stop = stop or threading.Event()
    n = [0]
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        try:
            env, body = decode_raw(sample.payload.to_bytes())
            line = {"key": key, "type": env.type, "t": env.t, "src": env.src, "seq": env.seq,
                    "body": to_jsonable(body)}
        except SchemaError as exc:
            line = {"key": key, "error": str(exc)}
        with lock:
            if stop.is_set():
                return
            out.write(json.dumps(line) + "\n")
            out.flush()
            n[0] += 1
            if count and n[0] >= count:
                stop.set()

    sub = session.declare_subscriber(keyexpr, on_sample)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        sub.undeclare()
    return n[0]
