"""agent_svc on the bus: start/stop a tracking session, publish its steps and status."""

from __future__ import annotations

import hashlib
import json
import re
import logging
import shutil
import tempfile
import threading
import time
from pathlib import Path

from agent_svc.pointing import PointingLearner
from agent_svc.policies import policy_for
from agent_svc.policies.rl import declared_mode
from agent_svc.recorder import SessionRecorder
from agent_svc.stack import StackRefused, check_stack, prepare_stack
from agent_svc.session import TrackingSession
from agent_svc.telescope import OUTAGE_BUDGET_S, BusTelescope
from services.runtime import ServiceRuntime, new_id
from shared.config import to_dict
from services.bus import BusError
from shared.protocol.messages import (AgentStart, AgentStatus, AgentStep, Command, IqRecord, ModelBlob, ModelQuery,
                                      RecordingStarted, Reply, SessionStarted)
from shared.paths import sessions_dir
from shared.scenario import from_dict

log = logging.getLogger(__name__)
REGISTRY_PREFIX = "registry:"
FILE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  # the registry's (trainer_svc/registry.py)
ENDED_KEPT = 16  # final statuses kept for clients that ask after the session (state's "ended")
PREEMPT_WAIT_S = 30.0  # a stopped session ends at its next move or dwell: a step at most


class AgentService:
    def __init__(self, rt: ServiceRuntime, config, sessions: Path | None = None):
        self.rt = rt
        self.sessions_dir = Path(sessions or getattr(rt.args, "sessions", None) or sessions_dir())
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.session: TrackingSession | None = None
        self.ended: dict[str, dict] = {}
        self.model = ""  # the running session's model, as asked for at its start or last switch
        self.status = AgentStatus(session_id="", phase="IDLE", policy="", t=0.0, step=0, error_deg=None,
                                  snr_db=None)
        rt.bus.serve_verbs("agent", {"start": lambda env, msg: self.start(msg),
                                     "stop": lambda env, msg: self.stop("stop from " + (env.src if env else "?")),
                                     "model": lambda env, msg: self.switch_model(msg.model)}, rt.worker)

    def resolve_model(self, spec: str) -> str:
        """A model path, fetching registry:NAME from the model registry (the trainer service) into the
        agent's model cache first: `<sessions>/.models/<name>-<sha256 of its weights and card, 12 hex>/`,
        written whole (a folder beside it, renamed into place) and reused when the same model comes
        again, so repeated switches neither grow the disk nor write outside the agent's folder."""
        if not spec.startswith(REGISTRY_PREFIX):
            return spec
        name = spec[len(REGISTRY_PREFIX):]
        if not MODEL_NAME.fullmatch(name):
            raise ValueError(f"registry: {name[:70]!r} is not a model name (letters, digits, '_', '.', '-')")
        blob = self.rt.bus.request(self.rt.keys.query("trainer", "model"), ModelQuery(name=name), timeout=30.0)
        if not isinstance(blob, ModelBlob):
            raise ValueError(f"registry: {getattr(blob, 'reason', blob)}")
        card = json.dumps(blob.card, sort_keys=True)
        digest = hashlib.sha256(blob.weights + card.encode()).hexdigest()[:12]
        cache = self.sessions_dir / ".models"
        directory = cache / f"{name}-{digest}"
        if not (directory / "policy.pt").is_file():
            cache.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=cache))
            (tmp / "policy.pt").write_bytes(blob.weights)
            (tmp / "card.json").write_text(card)
            try:
                tmp.rename(directory)
            except OSError:  # another fetch of the same model got there first: it is the same model
                shutil.rmtree(tmp, ignore_errors=True)
        return str(directory)

    def switch_model(self, spec: str) -> Reply:
        """Swap the running session's model between steps; a bad model leaves the current one."""
        session = self.session
        if session is None or not self.running():
            return Reply(accepted=False, reason="no session running")
        swap = getattr(session.policy, "swap_model", None)
        if swap is None:
            return Reply(accepted=False, reason=f"policy {session.policy.name!r} has no model to switch")
        try:
            path = self.resolve_model(spec)
            # The card's env says what the model was trained for: a model of another env mode reads
            # other observations and means other actions, whatever its file's shape allows.
            trained = declared_mode(path)  # a card that names none is left to the loader's shape check
            running = getattr(session.policy, "mode", trained)
            if trained is not None and trained != running:
                return Reply(accepted=False, reason=f"model not switched: {spec} was trained in the env's "
                                                    f"{trained!r} mode; the session's {session.policy.name!r} "
                                                    f"runs {running!r} models")
            swap(path)
        except (ValueError, BusError, OSError) as exc:
            return Reply(accepted=False, reason=f"model not switched: {exc}")
        self.model = spec
        log.info("session %s now uses model %s", self.status.session_id, spec)
        return Reply(accepted=True, reason=f"switched to {spec}")

    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, msg: AgentStart) -> Reply:
        """One atomic start: everything is checked (no session running, or preempt asked; the
        scenario, policy and model; the scenario against the running stack) before anything is
        touched; then the running session (preempt) ends, the stack is prepared and the new
        session starts.  A refused start changes nothing."""
        if self.running() and not msg.preempt:
            return Reply(accepted=False, reason=f"a session ({self.status.session_id}) is running; stop it first "
                                                "(or start with preempt)")
        try:
            scenario = from_dict(msg.scenario).with_seed(msg.seed)
            policy = policy_for(msg.policy, scenario, self.resolve_model(msg.model) if msg.model else None)
            states = check_stack(self.rt.bus, scenario)
        except (ValueError, BusError, OSError) as exc:  # a bad scenario, policy or model (an unreadable path), another stack
            return Reply(accepted=False, reason=str(exc))
        sid = msg.session_id or f"{time.strftime('%Y%m%dT%H%M%S')}-{new_id()[:6]}"
        # Both name files in the sessions folder: a name, never a path ("../x" would write elsewhere).
        for what, name in (("session_id", sid), ("record_path", msg.record_path or f"{sid}.jsonl")):
            if not FILE_NAME.fullmatch(name):
                return Reply(accepted=False, reason=f"{what} {name[:60]!r} must be a file name of letters, digits, "
                                                    "'_', '.' and '-' (not starting with '.')")
        path = self.sessions_dir / (msg.record_path or f"{sid}.jsonl")
        try:  # [agent] pointing_model: its file is read (and refused if damaged) before anything changes
            pointing = PointingLearner.for_scenario(scenario, self.sessions_dir, policy.name, sid)
        except ValueError as exc:
            return Reply(accepted=False, reason=str(exc))
        record_iq = msg.record_iq or scenario.agent.record_iq
        refused = self._check_receiver(states["sdr"], record_iq, sid)
        if refused:
            return Reply(accepted=False, reason=refused)
        if self.running():
            ended = self._end_running(f"preempted by session {sid}")
            if ended is not None:
                return Reply(accepted=False, reason=ended)
        try:
            prepare_stack(self.rt.bus, scenario, scenario.seed, states, f"new session {sid}")
        except StackRefused as exc:
            return Reply(accepted=False, reason=f"the stack could not be prepared: {exc}")
        iq = self._sdr_record(IqRecord(directory=record_iq, session_id=sid)) if record_iq else None
        if isinstance(iq, str):
            return Reply(accepted=False, reason=iq)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(scenario, policy, scenario.seed, sid, path,
                                                                bool(record_iq), pointing),
                                        name="agent-session", daemon=True)
        self.status = AgentStatus(session_id=sid, phase="IDLE", policy=msg.policy, t=scenario.t_start, step=0,
                                  error_deg=None, snr_db=None, message="starting", scenario=scenario.name,
                                  target=scenario.target)
        self.model = msg.model
        self._thread.start()
        iq_meta = iq.data.meta if iq is not None and isinstance(iq.data, RecordingStarted) else ""
        return Reply(accepted=True, reason="session started",
                     data=SessionStarted(session_id=sid, record=str(path), record_iq=iq_meta))

    def _check_receiver(self, sdr_state: dict, record_iq: str, sid: str) -> str:
        """Why the SDR cannot run this session (no receiver; a recording it cannot write), or ''."""
        device = sdr_state.get("device", "ok")
        if device != "ok":
            return f"sdr: {device}"
        if record_iq:
            iq = self._sdr_record(IqRecord(directory=record_iq, session_id=sid, check_only=True))
            if isinstance(iq, str):
                return iq
        return ""

    def _sdr_record(self, msg: IqRecord) -> Reply | str:
        """The SDR's accepting reply to a record command, or why it refused."""
        try:
            reply = self.rt.bus.request(self.rt.keys.cmd("sdr", "record"), msg, timeout=10.0)
        except BusError as exc:
            return f"sdr record: {exc}"
        if not isinstance(reply, Reply) or not reply.accepted:
            return f"sdr refused the IQ recording: {getattr(reply, 'reason', reply)}"
        return reply

    def _end_running(self, why: str) -> str | None:
        """Stop the running session and wait (bounded) until it has ended; None, or why not."""
        sid, thread = self.status.session_id, self._thread
        self._stop.set()
        log.info("session %s: %s", sid, why)
        thread.join(PREEMPT_WAIT_S)
        return None if not thread.is_alive() else f"session {sid} did not end within {PREEMPT_WAIT_S:g} s"

    def stop(self, why: str) -> Reply:
        if not self.running():
            return Reply(accepted=True, reason="no session running")
        self._stop.set()
        return Reply(accepted=True, reason=why)

    # --- the session thread ----------------------------------------------------------------
    def _publish_status(self, **changes) -> None:
        body = self.status.to_body() | changes
        self.status = AgentStatus(**body)
        self.rt.bus.publish(self.rt.keys.tm("agent", "status"), self.status, t=self.status.t)

    def _run(self, scenario, policy, seed, sid, path, record_iq: bool = False,
             pointing: PointingLearner | None = None) -> None:
        bus = self.rt.bus
        tel = BusTelescope(bus, scenario.ephemeris_target, to_dict(scenario.config.site), stop_event=self._stop,
                           outage_budget_s=getattr(self.rt.args, "outage_budget", OUTAGE_BUDGET_S))
        aims = pointing.wrap(tel) if pointing else tel  # the ephemeris through the pointing model
        rec = SessionRecorder(path, sid, scenario.to_dict(), policy.name, seed)
        wall0 = time.perf_counter()
        last_status = [0.0]

        def on_step(step: AgentStep) -> None:
            rec.step(step)
            if pointing:
                pointing.on_step(step)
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
                waiting = session.phase == "WAIT"
                self._publish_status(phase=session.phase if waiting else "PARKED", t=t,
                                     message="waiting: the target is out of the mount's reach" if waiting
                                     else "waiting for the target to rise")

        session = TrackingSession(scenario, policy, aims, sid, on_step, self._stop, on_park)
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
            if record_iq:
                self._end_iq_recording(sid)
        result.outages = list(tel.outages)
        result.ignored_reports = tel.ignored_reports
        summary = result.summary(scenario, policy.name, seed, time.perf_counter() - wall0)
        summary["record"] = str(path)
        summary["session_id"] = sid
        if pointing:
            try:
                summary["pointing_model"] = pointing.finish()
            except ValueError as exc:  # the file could not be read again or written: the samples are lost
                summary["pointing_model"] = str(exc)
                log.warning("session %s: %s", sid, exc)
            log.info("session %s: %s", sid, summary["pointing_model"])
        rec.close(summary)
        last = result.steps[-1] if result.steps else None
        self._publish_status(phase=result.phase, t=session.t, step=len(result.steps),
                             error_deg=last.error_deg if last else None, snr_db=last.aim_snr_db if last else None,
                             message=result.message, summary=summary)
        # Kept for the session's client, which may ask after a newer session has started (preempt).
        self.ended[sid] = self.status.to_body()
        while len(self.ended) > ENDED_KEPT:
            self.ended.pop(next(iter(self.ended)))
        log.info("session %s %s: %s", sid, result.phase, {k: summary[k] for k in ("mae_deg", "max_deg", "steps")})

    def _end_iq_recording(self, sid: str) -> None:
        try:
            self.rt.bus.request(self.rt.keys.cmd("sdr", "record_stop"), Command(commander=self.rt.bus.src,
                                                                               reason=f"session {sid} ended"),
                                timeout=10.0)
        except BusError as exc:  # the recording is valid up to its last dwell either way
            log.warning("session %s: the IQ recording's stop went unanswered (%s)", sid, exc)

    def state(self) -> dict:
        """The current (or last) session's status, and the last sessions' final ones by id."""
        return self.status.to_body() | {"ended": dict(self.ended), "model": self.model}

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)


def build(rt: ServiceRuntime, config) -> AgentService:
    return AgentService(rt, config)
