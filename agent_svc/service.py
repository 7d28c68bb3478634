"""agent_svc on the bus: start/stop a tracking session, publish its steps and status."""

from __future__ import annotations

import json
import logging
import tempfile
import threading
import time
from pathlib import Path

from agent_svc.policies import policy_for
from agent_svc.recorder import SessionRecorder
from agent_svc.session import TrackingSession
from agent_svc.telescope import BusTelescope
from services.runtime import ServiceRuntime, new_id
from shared.config import to_dict
from services.bus import BusError
from shared.messages import AgentModel, AgentStart, AgentStatus, AgentStep, ModelBlob, ModelQuery, Reply
from shared.paths import sessions_dir
from shared.scenario import from_dict

log = logging.getLogger(__name__)
REGISTRY_PREFIX = "registry:"


class AgentService:
    def __init__(self, rt: ServiceRuntime, config, sessions: Path | None = None):
        self.rt = rt
        self.sessions_dir = Path(sessions or getattr(rt.args, "sessions", None) or sessions_dir())
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.session: TrackingSession | None = None
        self.status = AgentStatus(session_id="", phase="IDLE", policy="", t=0.0, step=0, error_deg=None,
                                  snr_db=None)
        rt.bus.serve(rt.keys.cmd_all("agent"), self.on_command, rt.worker)

    # --- commands ------------------------------------------------------------------------
    def on_command(self, parts, env, msg):
        if parts.name == "start":
            if not isinstance(msg, AgentStart):
                return Reply(accepted=False, reason="start needs an agent.start message")
            return self.start(msg)
        if parts.name == "stop":
            return self.stop("stop from " + (env.src if env else "?"))
        if parts.name == "model":
            if not isinstance(msg, AgentModel):
                return Reply(accepted=False, reason="model needs an agent.model message")
            return self.switch_model(msg.model)
        return Reply(accepted=False, reason=f"unknown verb {parts.name!r}; known: start, stop, model")

    def resolve_model(self, spec: str) -> str:
        """A model path, fetching registry:NAME from the model registry (the trainer service) into a local file first."""
        if not spec.startswith(REGISTRY_PREFIX):
            return spec
        name = spec[len(REGISTRY_PREFIX):]
        blob = self.rt.bus.request(self.rt.keys.query("trainer", "model"), ModelQuery(name=name), timeout=30.0)
        if not isinstance(blob, ModelBlob):
            raise ValueError(f"registry: {getattr(blob, 'reason', blob)}")
        directory = Path(tempfile.mkdtemp(prefix=f"beamlock-model-{name}-"))
        (directory / "policy.pt").write_bytes(blob.weights)
        (directory / "card.json").write_text(json.dumps(blob.card))
        return str(directory)

    def switch_model(self, spec: str) -> Reply:
        """Swap the running session's model between steps; a bad model leaves the current one."""
        session = self.session
        if session is None or self._thread is None or not self._thread.is_alive():
            return Reply(accepted=False, reason="no session running")
        swap = getattr(session.policy, "swap_model", None)
        if swap is None:
            return Reply(accepted=False, reason=f"policy {session.policy.name!r} has no model to switch")
        try:
            swap(self.resolve_model(spec))
        except (ValueError, BusError) as exc:
            return Reply(accepted=False, reason=f"model not switched: {exc}")
        log.info("session %s now uses model %s", self.status.session_id, spec)
        return Reply(accepted=True, reason=f"switched to {spec}")

    def start(self, msg: AgentStart) -> Reply:
        if self._thread is not None and self._thread.is_alive():
            return Reply(accepted=False, reason=f"a session ({self.status.session_id}) is running; stop it first")
        try:
            scenario = from_dict(msg.scenario).with_seed(msg.seed)
            policy = policy_for(msg.policy, scenario, self.resolve_model(msg.model) if msg.model else None)
        except (ValueError, BusError) as exc:  # a bad scenario, an unknown policy or model, an unusable file
            return Reply(accepted=False, reason=str(exc))
        sid = msg.session_id or f"{time.strftime('%Y%m%dT%H%M%S')}-{new_id()[:6]}"
        path = Path(msg.record_path) if msg.record_path else self.sessions_dir / f"{sid}.jsonl"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(scenario, policy, scenario.seed, sid, path),
                                        name="agent-session", daemon=True)
        self.status = AgentStatus(session_id=sid, phase="IDLE", policy=msg.policy, t=scenario.t_start, step=0,
                                  error_deg=None, snr_db=None, message="starting", scenario=scenario.name,
                                  target=scenario.target)
        self._thread.start()
        return Reply(accepted=True, reason="session started", data={"session_id": sid, "record": str(path)})

    def stop(self, why: str) -> Reply:
        if self._thread is None or not self._thread.is_alive():
            return Reply(accepted=True, reason="no session running")
        self._stop.set()
        return Reply(accepted=True, reason=why)

    # --- the session thread ----------------------------------------------------------------
    def _publish_status(self, **changes) -> None:
        body = self.status.to_body() | changes
        self.status = AgentStatus(**body)
        self.rt.bus.publish(self.rt.keys.tm("agent", "status"), self.status, t=self.status.t)

    def _run(self, scenario, policy, seed, sid, path) -> None:
        bus = self.rt.bus
        tel = BusTelescope(bus, scenario.target, to_dict(scenario.config.site))
        rec = SessionRecorder(path, sid, scenario.to_dict(), policy.name, seed)
        wall0 = time.perf_counter()
        last_status = [0.0]

        def on_step(step: AgentStep) -> None:
            rec.step(step)
            bus.publish(self.rt.keys.tm("agent", "step"), step, t=step.t)
            now = time.perf_counter()
            if now - last_status[0] > 0.2:  # status at <= 5 Hz of wall time, not every step
                last_status[0] = now
                self._publish_status(phase=step.phase, t=step.t, step=step.step, error_deg=step.error_deg,
                                     snr_db=step.aim_snr_db, message="")

        def on_park(t: float) -> None:
            now = time.perf_counter()
            if now - last_status[0] > 0.2:
                last_status[0] = now
                self._publish_status(phase="PARKED", t=t, message="waiting for the target to rise")

        session = TrackingSession(scenario, policy, tel, sid, on_step, self._stop, on_park)
        self.session = session
        try:
            result = session.run()
        except Exception as exc:  # report, never die silently
            log.exception("session %s failed", sid)
            result = session.result
            result.phase, result.message = "ERROR", f"{type(exc).__name__}: {exc}"
        finally:
            tel.stop_mount(f"session {sid} ended")
            tel.close()
        summary = result.summary(scenario, policy.name, seed, time.perf_counter() - wall0)
        summary["record"] = str(path)
        summary["session_id"] = sid
        rec.close(summary)
        last = result.steps[-1] if result.steps else None
        self._publish_status(phase=result.phase, t=session.t, step=len(result.steps),
                             error_deg=last.error_deg if last else None, snr_db=last.aim_snr_db if last else None,
                             message=result.message, summary=summary)
        log.info("session %s %s: %s", sid, result.phase, {k: summary[k] for k in ("mae_deg", "max_deg", "steps")})

    def state(self) -> dict:
        return self.status.to_body()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)


def build(rt: ServiceRuntime, config) -> AgentService:
    return AgentService(rt, config)
