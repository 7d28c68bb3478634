"""The operator's training commands on the bus, for the `beamlock` CLI and the viewer: the
workers, the jobs, submitting one and following it to its end, and putting a model on the dish.

Every answer about a job comes from the trainer's job board (`trainer/query/jobs`); the progress
telemetry only says when to ask again, so a forged `done` ends nothing.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from services.bus import Bus, BusError
from services.control import ClientError
from shared.protocol.messages import (AgentModel, JobAccepted, JobList, JobRef, JobSummary, ModelList, Reply, TrainJob,
                                      WorkerState)

ASK_TIMEOUT_S = 10.0   # the board's or the workers' answer to a listing
SUBMIT_TIMEOUT_S = 30.0  # the board hands the job to a worker (10 s each) before it answers
POLL_S = 1.0
BOARD_SILENCE_S = 30.0  # the board has not answered about a followed job for this long: give up
MODEL_TIMEOUT_S = 60.0   # the agent fetches the model from the registry (30 s) and swaps it


def workers(bus: Bus, wait_s: float = 2.0) -> list[WorkerState]:
    """Every worker's state (one answer each), by name."""
    found = [m for m, _ in bus.answers(bus.keys.at_all("worker", "state"), timeout=wait_s) if isinstance(m, WorkerState)]
    return sorted(found, key=lambda w: w.worker)


def _ask(bus: Bus, key: str, msg, answer: type, who: str, timeout: float = ASK_TIMEOUT_S, refused: str = ""):
    """The typed answer (or an accepted reply, for answer=Reply) to one request; ClientError naming
    `who` for no answer, or a refusal with its reason."""
    try:
        r = bus.request(key, msg, timeout=timeout)
    except BusError as exc:
        raise ClientError(f"{who}: {exc}") from None
    if not isinstance(r, answer) or (answer is Reply and not r.accepted):
        raise ClientError(f"{refused or who + ':'} {getattr(r, 'reason', r)}".strip())
    return r


def evaluation(e) -> tuple:
    """(median_mae_deg, lost, episodes, mae_deg) of a held-out evaluation: a card's `eval` (a map), a
    progress report or a job's curve point (fields); None for each it lacks."""
    get = e.get if isinstance(e, dict) else lambda k: getattr(e, k, None)
    return tuple(get(k) for k in ("median_mae_deg", "lost", "episodes", "mae_deg"))


def held_out(e) -> str:
    """A held-out evaluation as every command shows it: the median over its episodes of each one's
    MAE, and how many of its episodes lost their target.  The mean over every step (mae_deg) is not
    it: one lost episode can be most of that."""
    median, lost, episodes, mean = evaluation(e)
    if median is None:  # an evaluation from before the median was kept: its mean, said as such
        return f"mean MAE {mean:.4f} deg" if mean is not None else "-"
    return f"median MAE {median:.4f} deg, {lost}/{episodes} episodes lost"


def jobs(bus: Bus) -> list[JobSummary]:
    return _ask(bus, bus.keys.query("trainer", "jobs"), None, JobList, "the trainer's job board").jobs


def models(bus: Bus) -> list[dict]:
    return _ask(bus, bus.keys.query("trainer", "models"), None, ModelList, "the model registry").models


def submit(bus: Bus, job: TrainJob) -> tuple[str, str]:
    """(job id, worker), or ClientError with the board's reason (no worker free, ...)."""
    r = _ask(bus, bus.keys.cmd("trainer", "submit"), job, Reply, "the trainer's job board", SUBMIT_TIMEOUT_S,
             "job refused:")
    if not isinstance(r.data, JobAccepted):
        raise ClientError(f"the trainer's job board accepted the job without saying which it is: {r.reason}")
    return r.data.job_id, r.data.worker


def cancel(bus: Bus, job_id: str) -> str:
    return _ask(bus, bus.keys.cmd("trainer", "cancel"), JobRef(job_id=job_id), Reply, "the trainer's job board",
                SUBMIT_TIMEOUT_S, "not cancelled:").reason


def job(bus: Bus, job_id: str) -> JobSummary:
    for j in jobs(bus):
        if j.job_id == job_id:
            return j
    raise ClientError(f"the job board does not know job {job_id}")


def follow_job(bus: Bus, job_id: str, on_change: Callable[[JobSummary], None] | None = None,
               timeout_s: float | None = None) -> JobSummary:
    """Follow a job to its end (done, failed or cancelled): its board entry at the end.  on_change
    gets the entry each time its state, worker or timesteps change.  A `lost` job is waited for:
    it resumes when a worker is free.  ClientError after timeout_s, or when the board is silent
    for BOARD_SILENCE_S."""
    hint = threading.Event()  # any job's progress: a reason to ask the board sooner
    sub = bus.transport.subscribe(bus.keys.tm("trainer", "progress"), lambda k, payload: hint.set())
    t0 = last_answer = time.monotonic()
    seen = None
    try:
        while True:
            try:
                entry = job(bus, job_id)
                last_answer = time.monotonic()
            except ClientError as exc:
                if time.monotonic() - last_answer > BOARD_SILENCE_S:
                    raise ClientError(f"{exc} (no answer about job {job_id} for {BOARD_SILENCE_S:g} s)") from None
                entry = None
            if entry is not None:
                now = (entry.state, entry.worker, entry.timesteps, len(entry.curve))
                if now != seen and on_change is not None:
                    on_change(entry)
                seen = now
                if entry.state in ("done", "failed", "cancelled"):
                    return entry
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise ClientError(f"job {job_id} has not ended after {timeout_s:g} s (it is {seen[0] if seen else '?'})")
            hint.wait(POLL_S)
            hint.clear()
    finally:
        sub.undeclare()


def use_model(bus: Bus, name: str) -> str:
    """Put registry model NAME on the running session, between steps; the agent checks it against
    the policy it replaces and refuses a mismatch, saying why (ClientError)."""
    return _ask(bus, bus.keys.cmd("agent", "model"), AgentModel(model=f"registry:{name}"), Reply, "agent",
                MODEL_TIMEOUT_S).reason  # refused: "agent: model not switched: <why>"
