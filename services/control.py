"""The operator's commands on the bus, shared by the `beamlock` CLI and the viewer's buttons:
check a scenario against the running stack, then start its session.

Every check comes before the first command, so a refused start changes nothing.
"""

from __future__ import annotations

from services.bus import Bus, BusError
from shared.config import to_dict
from shared.messages import AgentStart, Command, Reply, ServiceState, SimLoad
from shared.scenario import Scenario


class ClientError(RuntimeError):
    """Something the user can fix: says what and how."""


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
