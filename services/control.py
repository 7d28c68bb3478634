"""The operator's commands on the bus, shared by the `beamlock` CLI and the viewer's buttons:
start a session, and follow it to its end.

Starting is one request to the agent, which checks everything before it changes anything
(agent_svc/stack.py), so a refused start leaves the stack and any running session as they were.
A session's outcome is trusted only from the agent that accepted it: its answers carry the
replier id the network gives them, and a status published by anyone else (a forged `DONE`) is
only a hint to ask that agent.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from services.bus import Bus, BusError
from shared.protocol.messages import AGENT_ENDED, AgentStart, Reply, ServiceState
from shared.scenario import Scenario

START_TIMEOUT_S = 60.0    # the agent checks the stack, may end a preempted session (30 s), then prepares it
AGENT_SILENCE_S = 15.0    # the agent that runs a session has not answered for this long: the session is lost
POLL_S = 1.0              # how often the follower asks the agent, between status hints


class ClientError(RuntimeError):
    """Something the user can fix: says what and how."""


def start_track(bus: Bus, scenario: Scenario, policy: str, seed: int, session_id: str, model: str = "",
                preempt: bool = False, record_iq: str = "") -> str:
    """Ask the agent to start the session; returns the agent's id (whose answers alone are trusted
    about this session).  Raises ClientError with the agent's reason when it refuses.  record_iq: a
    directory on the SDR's host for the session's IQ (SigMF), else the scenario's [agent] record_iq."""
    msg = AgentStart(scenario=scenario.to_dict(), policy=policy, seed=seed, session_id=session_id, model=model,
                     preempt=preempt, record_iq=record_iq)
    try:
        answers = bus.answers(bus.keys.cmd("agent", "start"), msg, timeout=START_TIMEOUT_S)
    except BusError as exc:
        raise ClientError(f"agent: {exc}") from None
    repliers = sorted({who for _, who in answers})
    if not answers:
        key = bus.keys.cmd("agent", "start")
        raise ClientError(f"agent: no answer on {key} (is the agent running?){bus.refusal_hint(key)}")
    if len(repliers) > 1:
        # Two services answer as the agent: at most one is, and nothing here can tell which.
        raise ClientError(f"{len(repliers)} services answer as the agent ({', '.join(repliers)}); refusing to "
                          "trust any of them: stop the impostor, or secure the router (docs/SECURITY.md)")
    reply, agent_id = answers[0]
    if not isinstance(reply, Reply) or not reply.accepted:
        raise ClientError(f"agent refused: {getattr(reply, 'reason', reply)}")
    return agent_id


def follow_session(bus: Bus, agent_id: str, session_id: str, hint: threading.Event, timeout_s: float,
                   silence_s: float = AGENT_SILENCE_S, on_state: Callable[[dict], None] | None = None) -> dict:
    """Wait until the agent `agent_id` reports `session_id` ended; returns its last status body.

    `hint` is set by anything that suggests the end (a published status): the agent is then asked
    at once, else every POLL_S.  Raises ClientError, saying how long it waited, when the session
    does not end within timeout_s or the agent stops answering for silence_s (killed, cut off or
    restarted: a restarted agent has another id and does not know the session)."""
    t0 = last_heard = time.monotonic()
    key = bus.keys.state("agent")
    while True:
        try:
            st = bus.request(key, timeout=min(5.0, silence_s), replier=agent_id)
        except BusError as exc:
            # Counted to now, after the request's own wait: the silence it just measured counts.
            silent = time.monotonic() - last_heard
            if silent > silence_s:
                raise ClientError(f"the agent running session {session_id} has not answered for "
                                  f"{silent:.0f} s ({exc}); its outcome is unknown") from None
        else:
            last_heard = time.monotonic()
            state = st.state if isinstance(st, ServiceState) else {}
            body = state if state.get("session_id") == session_id else state.get("ended", {}).get(session_id)
            if body is None:
                raise ClientError(f"the agent does not know session {session_id} (it reports "
                                  f"{state.get('session_id') or 'none'}); its outcome is unknown")
            if on_state is not None:  # what the agent itself says of the session: a live line shows this
                on_state(body)
            if body.get("phase") in AGENT_ENDED:
                return body
        if time.monotonic() - t0 > timeout_s:
            raise ClientError(f"session {session_id} did not finish within {timeout_s:g} s")
        hint.wait(POLL_S)
        hint.clear()
