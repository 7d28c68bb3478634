"""What the CLI does on the bus: find live services, run a tracking session, watch keys."""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass

from services.bus import Bus, BusError, Worker
from services.control import AGENT_SILENCE_S, ClientError, follow_session, start_track
from services.runtime import new_id
from services.zenoh_conf import open_session, zenoh_settings
from services.transport import as_transport
from shared.protocol import keys as keymod
from shared.protocol.messages import AGENT_ENDED, AgentStatus, Command, ServiceState
from shared.scenario import Scenario
from shared.protocol.schema import SchemaError, decode, decode_raw, to_jsonable


def connect(endpoint: str):
    """A client session on the router at endpoint (credentials and TLS from the environment, as
    services.zenoh_conf reads them); a ClientError that says which of no router, a refused login
    or a failed TLS handshake it was."""
    try:
        settings = zenoh_settings(mode="client", connect=[endpoint], wait_for_router=False)
    except ValueError as exc:
        raise ClientError(str(exc)) from None
    try:
        return open_session(settings)
    except ConnectionError as exc:
        why = str(exc)
        raise ClientError(why + ("; start one with `beamlock up`" if why.startswith("no zenoh router") else "")) from None


@dataclass
class Alive:
    service: str
    instance: str
    key: str


def live_services(link, site: str, wait_s: float = 1.0, need: tuple[str, ...] = ()) -> dict[str, list[Alive]]:
    """Liveliness tokens seen within wait_s (returns early once every service in `need` is seen).
    `link` is a zenoh session or any Transport (the unit tests' memory bus)."""
    found: dict[str, list[Alive]] = {}
    lock = threading.Lock()
    done = threading.Event()

    def on_token(key: str, alive: bool) -> None:
        try:
            p = keymod.parse(key)
        except keymod.KeyError_:
            return
        with lock:
            lst = found.setdefault(p.service, [])
            if not alive:
                found[p.service] = [a for a in lst if a.instance != p.name]
            elif all(a.instance != p.name for a in lst):
                lst.append(Alive(p.service, p.name, key))
            if need and all(found.get(s) for s in need):
                done.set()

    sub = as_transport(link).watch_liveliness(keymod.Keys(site).alive_all(), on_token, history=True)
    done.wait(wait_s)
    sub.undeclare()
    with lock:
        return {k: list(v) for k, v in found.items() if v}


def service_states(link, site: str, timeout: float = 2.0) -> list[ServiceState]:
    """Every service's state on the site (one get on the state wildcard, one reply each)."""
    out = []
    for ok, _err, _replier in as_transport(link).get(keymod.Keys(site).state_all(), None, timeout):
        if ok is None:
            continue
        try:
            _, msg = decode(ok)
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


def format_status_line(st: AgentStatus | dict, utc_offset_h: float) -> str:
    """One line of a session's status: an agent.status, or the agent's state of the session (a dict)."""
    get = st.get if isinstance(st, dict) else lambda k, default=None: getattr(st, k, default)
    t = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(get("t", 0.0)) + utc_offset_h * 3600))
    err = f"{get('error_deg'):.4f} deg" if get("error_deg") is not None else "-"
    snr = f"{get('snr_db'):5.1f} dB" if get("snr_db") is not None else "-"
    sign = "+" if utc_offset_h >= 0 else "-"
    return (f"{t} UTC{sign}{abs(utc_offset_h):g}  {get('phase', '?'):<8} step {int(get('step', 0)):>5}  "
            f"error {err:>12}  SNR {snr}")


def run_track(session, scenario: Scenario, policy: str, seed: int, *, show_status: bool = True,
              timeout_s: float = 3600.0, model: str = "", silence_s: float = AGENT_SILENCE_S) -> dict:
    """Start the session on the agent, show its live status, and return its summary as the agent that
    runs it reports it (services.control: published statuses are only hints)."""
    site = scenario.config.site
    keys = keymod.Keys(site.name)
    bus = Bus(session, keys, "cli", f"track-{new_id()[:6]}")
    worker = Worker("cli-status")
    hint = threading.Event()
    sid = f"{scenario.name}-{policy}-{seed}-{new_id()[:6]}"
    tty = show_status and sys.stderr.isatty()
    last_print = [0.0]

    def on_status(key, env, st: AgentStatus) -> None:
        # A published status is a hint only (anyone who may publish there can say anything): it makes
        # follow_session ask the agent that runs the session, whose answer the live line shows.
        if st.session_id == sid:
            hint.set()

    def show(body: dict) -> None:
        if not show_status:
            return
        now = time.monotonic()
        if tty or now - last_print[0] > 5.0 or body.get("phase") in AGENT_ENDED:
            last_print[0] = now
            line = format_status_line(body, site.utc_offset_hours)
            print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    bus.subscribe(keys.tm("agent", "status"), on_status, worker)
    wall0 = time.perf_counter()
    try:
        agent_id = start_track(bus, scenario, policy, seed, sid, model)
        body = follow_session(bus, agent_id, sid, hint, timeout_s, silence_s, on_state=show)
        final = dict(body.get("summary") or {"phase": body.get("phase"), "message": body.get("message", "")})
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


def echo(link, keyexpr: str, count: int = 0, out=sys.stdout, stop: threading.Event | None = None) -> int:
    """Print each sample on keyexpr as one JSON line; returns how many were printed."""
    stop = stop or threading.Event()
    n = [0]
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        try:
            env, body = decode_raw(payload)
            line = {"key": key, "type": env.type, "t": env.t, "src": env.src, "seq": env.seq,
                    "body": to_jsonable(body)}
        except SchemaError as exc:
            line = {"key": key, "error": str(exc)}
        with lock:
            if stop.is_set():
                return
            try:
                out.write(json.dumps(line) + "\n")
                out.flush()
            except BrokenPipeError:  # the reader went away (`beamlock echo ... | head`): stop quietly
                stop.set()
                return
            n[0] += 1
            if count and n[0] >= count:
                stop.set()

    sub = as_transport(link).subscribe(keyexpr, on_sample)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        sub.undeclare()
    return n[0]
