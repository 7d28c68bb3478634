"""What the page's buttons do on the bus: start, stop and stow, each a real command whose
reply (accepted, or rejected and why) is shown to the operator.

Commands run one at a time on their own worker, never on viser's or Zenoh's
threads: a start waits for the previous session to end, which takes a step.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable

from services.bus import Bus, BusError, Worker
from services.control import ClientError, start_track
from services.runtime import new_id
from shared.physics.astro import CATALOGUE
from shared.config import ConfigError, read_toml
from shared.protocol.messages import AGENT_ENDED, Command, Reply, ServiceState
from shared.protocol.policies import NAMES as POLICIES
from shared.scenario import Scenario, from_dict, resolve_target_files
from shared.physics.targets import TargetSpecError, make_track
from viewer_svc.model import target_label

log = logging.getLogger(__name__)

Notify = Callable[[str, bool], None]


def load_targets(path: str | Path, site) -> dict[str, dict]:
    """Extra targets from a TOML file of `[targets."NAME"]` tables, each a target spec, checked now."""
    p = Path(path)
    raw = read_toml(p)
    unknown = sorted(set(raw) - {"targets"})
    if unknown:
        raise ConfigError(f"{p}: unknown section(s) {', '.join(unknown)}; expected [targets.\"NAME\"] tables")
    out = {}
    for name, spec in (raw.get("targets") or {}).items():
        if not isinstance(spec, dict):
            raise ConfigError(f"{p}: targets.{name} must be a table (a target spec)")
        # A TLE `file` is named relative to the list, and read here: the spec then travels whole.
        spec = resolve_target_files(spec, p.parent, f"{p}: targets.{name}:")
        try:
            make_track(spec, site)
        except TargetSpecError as exc:
            raise ConfigError(f"{p}: targets.{name}: {exc}") from None
        out[str(name)] = dict(spec)
    return out


def target_options(base: Scenario, extra: dict[str, dict] | None = None) -> dict[str, dict]:
    """The target dropdown: the base scenario's own target first, then the catalogue, then `extra`."""
    options: dict[str, dict] = {}
    own = target_label(base.target)
    if base.target.get("kind") != "catalog":
        options[f"{own} ({base.name})"] = dict(base.target)
    for name in CATALOGUE:
        options[name] = {"kind": "catalog", "name": name}
    for name, spec in (extra or {}).items():
        options.setdefault(name, spec)
    return options


def initial_target(base: Scenario) -> str:
    own = target_label(base.target)
    return own if base.target.get("kind") == "catalog" else f"{own} ({base.name})"


def with_target(base: Scenario, target: dict) -> Scenario:
    raw = base.to_dict()
    raw["target"] = dict(target)
    if dict(target) != base.target:
        raw["agent"]["ephemeris"] = {}  # the base scenario's own ephemeris is of its own target
    return from_dict(raw, source=base.source)


class Controller:
    def __init__(self, bus: Bus, base: Scenario, notify: Notify, wait_s: float = 30.0,
                 extra_targets: dict[str, dict] | None = None):
        self.bus = bus
        self.base = base
        self.notify = notify
        self.wait_s = wait_s
        self.options = target_options(base, extra_targets)
        self.worker = Worker("viewer-commands")

    # --- the buttons (return at once; the work and its report happen on the worker) ------
    def start(self, target: str, policy: str) -> None:
        self.worker.submit(lambda: self._report("start", lambda: self.do_start(target, policy)))

    def stop(self) -> None:
        self.worker.submit(lambda: self._report("stop", self.do_stop))

    def stow(self) -> None:
        self.worker.submit(lambda: self._report("stow", self.do_stow))

    def use_model(self, name: str) -> None:
        self.worker.submit(lambda: self._report("use model", lambda: self.do_use_model(name)))

    def _report(self, what: str, fn: Callable[[], str]) -> None:
        try:
            text = fn()
        except (ClientError, BusError, ConfigError, ValueError) as exc:
            log.warning("%s rejected: %s", what, exc)
            self.notify(f"{what} rejected: {exc}", False)
            return
        log.info("%s: %s", what, text)
        self.notify(f"{what}: {text}", True)

    # --- what they do (callable directly, e.g. from tests) ---------------------------------
    def _request(self, service: str, verb: str, msg) -> Reply:
        reply = self.bus.request(self.bus.keys.cmd(service, verb), msg, timeout=10.0)
        if not isinstance(reply, Reply):
            raise ClientError(f"{service} {verb}: unexpected answer {reply.TYPE}")
        if not reply.accepted:
            raise ClientError(f"{service} refused {verb}: {reply.reason}")
        return reply

    def agent_phase(self) -> tuple[str, str]:
        st = self.bus.request(self.bus.keys.state("agent"), timeout=5.0)
        if not isinstance(st, ServiceState):
            raise ClientError("agent: no state")
        return st.state.get("session_id", ""), st.state.get("phase", "")

    def _end_session(self, why: str) -> str:
        """Stop the agent's session, if one runs, and wait until it has ended."""
        sid, phase = self.agent_phase()
        if not sid or phase in AGENT_ENDED:
            return "no session was running"
        self._request("agent", "stop", Command(commander=self.bus.src, reason=why))
        deadline = time.monotonic() + self.wait_s
        while time.monotonic() < deadline:
            now_sid, now_phase = self.agent_phase()
            if now_sid != sid or now_phase in AGENT_ENDED:
                return f"session {sid} {now_phase.lower()}"
            time.sleep(0.1)
        raise ClientError(f"session {sid} did not stop within {self.wait_s:g} s")

    def do_start(self, target: str, policy: str) -> str:
        if target not in self.options:
            raise ValueError(f"unknown target {target!r}; known: {', '.join(self.options)}")
        if policy not in POLICIES:
            raise ValueError(f"unknown policy {policy!r}; known: {', '.join(POLICIES)}")
        scenario = with_target(self.base, self.options[target])
        sid = f"viewer-{target.split()[0].replace('*', '')}-{policy}-{new_id()[:6]}"
        # One request: the agent checks it all, and only then ends the running session (preempt).
        # A start the stack would refuse leaves the running session alone.
        before, phase = self.agent_phase()
        start_track(self.bus, scenario, policy, scenario.seed, sid, preempt=True)
        ended = f"session {before} preempted" if before and phase not in AGENT_ENDED else "no session was running"
        return f"tracking {target} with {policy} (session {sid}; {ended})"

    def do_stop(self) -> str:
        return self._end_session("stop from the viewer")

    def do_stow(self) -> str:
        ended = self._end_session("stow from the viewer")
        reply = self._request("mount", "stow", Command(commander=self.bus.src, reason="stow from the viewer"))
        return f"mount stowing (command {reply.cmd_id}; {ended})"

    def do_use_model(self, name: str) -> str:
        from services.training import use_model

        return f"{use_model(self.bus, name)} (registry model {name})"

    def close(self) -> None:
        self.worker.close()
