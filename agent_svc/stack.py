"""What the agent checks on the stack before a session, and then prepares (DESIGN: a refused
request changes nothing, so every check comes before the first change).

Checks: the scenario's [site], [mount] and [receiver] against what the running mount and SDR
were started with.  Preparation, once everything passed: the SDR forgets the last session's
noise floor, the simulator (where the mount drives one) loads the scenario's world, and the
mount stops whatever it was doing.
"""

from __future__ import annotations

from services.bus import Bus, BusError
from shared.config import to_dict
from shared.protocol.messages import Command, Reply, ServiceState, SimLoad
from shared.scenario import Scenario

STATE_TIMEOUT_S = 10.0
PREPARE_TIMEOUT_S = 30.0


class StackRefused(ValueError):
    """The stack cannot run this scenario as it stands; says what differs or what failed."""


def check_stack(bus: Bus, scenario: Scenario) -> dict[str, dict]:
    """The running mount's and SDR's states, after checking them against the scenario."""
    states: dict[str, dict] = {}
    for service in ("mount", "sdr"):
        try:
            st = bus.request(bus.keys.state(service), timeout=STATE_TIMEOUT_S)
        except BusError as exc:
            raise StackRefused(f"{service}: {exc}") from None
        states[service] = st.state if isinstance(st, ServiceState) else {}
    wanted = {("mount", "mount"): scenario.config.mount, ("mount", "site"): scenario.config.site,
              ("sdr", "receiver"): scenario.config.receiver}
    problems = []
    for (service, section), cfg in wanted.items():
        have = states[service].get(section, {})
        diff = [f"{k} = {have.get(k)!r} (scenario: {v!r})" for k, v in to_dict(cfg).items() if have.get(k) != v]
        if diff:
            problems.append(f"[{section}] of the running {service}: " + ", ".join(diff))
    if problems:
        raise StackRefused("the running stack is configured differently from the scenario; restart it with "
                           "`beamlock up --config SCENARIO` or let `beamlock track` start its own:\n  "
                           + "\n  ".join(problems))
    return states


def prepare_stack(bus: Bus, scenario: Scenario, seed: int, states: dict[str, dict], why: str) -> None:
    """Reset the SDR, load the simulator's world (if it has one to play), stop the mount."""
    keys = bus.keys
    steps = [("sdr", keys.cmd("sdr", "reset"), Command(commander=bus.src, reason=why))]
    # The simulator holds the world when it drives the dish, and the sky and receiver when a real mount
    # does (`dish = "telemetry"`, e.g. a rotator on Hamlib's rotctld).
    if states["mount"].get("mount", {}).get("driver") == "sim" or scenario.config.sim.dish == "telemetry":
        steps.append(("simulator", keys.cmd("sim", "load"), SimLoad(scenario=scenario.to_dict(), seed=seed)))
    steps.append(("mount", keys.cmd("mount", "stop"), Command(commander=bus.src, reason=why)))
    for what, key, msg in steps:
        try:
            reply = bus.request(key, msg, timeout=PREPARE_TIMEOUT_S)
        except BusError as exc:
            raise StackRefused(f"{what}: {exc}") from None
        if not isinstance(reply, Reply) or not reply.accepted:
            raise StackRefused(f"{what} refused: {getattr(reply, 'reason', reply)}")
