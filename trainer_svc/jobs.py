"""The job board: which training jobs run on which worker, and what happens when a worker goes.

Pure bookkeeping, no bus: `trainer_svc/service.py` feeds it the workers' liveliness, the jobs
submitted, the workers' checkpoints and ends, and does what it answers (hand a job to a worker).

A job's life:

    running --(worker's job_end)--> done | failed | cancelled
    running --(worker lost)-------> lost --(a worker free)--> running (attempt + 1, from its last
                                                                        checkpoint, or from the start)

A new job goes only to an idle worker, or is refused ("no worker is free"): the board queues
nothing a person submitted, so a submit's answer says where the job runs.  Only a lost job
waits, for the next worker that is free.  Each attempt has a number, and a report from an older
attempt (a worker that was thought lost comes back) is refused.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import msgspec

from shared.protocol.messages import JOB_ENDS, MAX_CURVE_POINTS, JobSummary, TrainJob
from shared.protocol.states import JOB_TRANSITIONS, JobState, check_transition

MAX_ATTEMPTS = 5  # a job lost this many times is failed for good: something about it kills workers
KEPT_ENDED = 64   # ended jobs the board still lists


class JobRefused(ValueError):
    """A request the board turns down; nothing about any job changed."""


@dataclass
class Worker:
    name: str
    host: str = ""
    device: str = "cpu"
    cores: int = 1
    seen_t: float = 0.0


@dataclass
class Job:
    job_id: str
    spec: dict                    # the TrainJob's fields
    worker: str
    attempt: int = 1
    state: str = JobState.RUNNING
    submitted_t: float = 0.0
    started_t: float = 0.0
    ended_t: float | None = None
    reason: str = ""
    timesteps: int = 0            # the last progress report's
    checkpoint: bytes = b""
    checkpoint_timesteps: int = 0
    resumed_from: list[int] = field(default_factory=list)  # each later attempt's starting timesteps
    curve: list[dict] = field(default_factory=list)         # held-out evaluations: timesteps, MAE, efficiency
    model: str = ""               # the registry name, once done
    events: list[dict] = field(default_factory=list)        # (t, what) for `beamlock jobs --show`

    def summary(self) -> JobSummary:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("checkpoint", "spec")}
        return msgspec.convert(d | {"policy": self.spec["policy"], "total": self.spec["timesteps"],
                                    "name": self.model_name}, JobSummary)

    @property
    def model_name(self) -> str:
        return self.spec.get("name") or f"{self.spec['policy']}-{self.job_id}"


class JobBoard:
    def __init__(self, clock=time.time):
        self.clock = clock
        self.workers: dict[str, Worker] = {}
        self.jobs: dict[str, Job] = {}

    # --- workers ---------------------------------------------------------------------------
    def worker_seen(self, w: Worker) -> None:
        self.workers[w.name] = dataclasses.replace(w, seen_t=self.clock())

    def worker_lost(self, name: str) -> list[Job]:
        """The worker's token went: its running job is lost (to resume elsewhere), or failed for good
        after MAX_ATTEMPTS.  The jobs it had, changed."""
        self.workers.pop(name, None)
        lost = []
        for job in self.jobs.values():
            if job.state == "running" and job.worker == name:
                now = self.clock()
                if job.attempt >= MAX_ATTEMPTS:
                    self._end(job, "failed", f"worker {name} lost, attempt {job.attempt} of {MAX_ATTEMPTS}: given up")
                else:
                    job.state = check_transition(JOB_TRANSITIONS, job.state, JobState.LOST)
                    job.reason = (
                        f"attempt {job.attempt} failed: worker {name} lost at {job.timesteps} steps; resumes from "
                        f"{job.checkpoint_timesteps if job.checkpoint else 0} when a worker is free")
                    job.events.append({"t": now, "event": "lost", "reason": job.reason})
                lost.append(job)
        return lost

    def busy(self) -> set[str]:
        return {j.worker for j in self.jobs.values() if j.state == "running"}

    def idle(self) -> list[str]:
        """Idle workers, the longest known first (a stable choice)."""
        busy = self.busy()
        return [w.name for w in sorted(self.workers.values(), key=lambda w: (w.seen_t, w.name)) if w.name not in busy]

    # --- jobs --------------------------------------------------------------------------------
    def candidates(self, job: TrainJob) -> list[str]:
        """The workers a new job may go to, in order; raises JobRefused when there is none."""
        idle = self.idle()
        if job.worker:
            if job.worker not in self.workers:
                raise JobRefused(f"no worker {job.worker!r}; known: {', '.join(sorted(self.workers)) or 'none'}")
            if job.worker not in idle:
                raise JobRefused(f"worker {job.worker!r} is busy with job {self._job_on(job.worker)}")
            return [job.worker]
        if not idle:
            raise JobRefused("no worker is free: " + (", ".join(f"{w} runs {self._job_on(w)}" for w in sorted(self.workers))
                                                      or "none is connected"))
        names = {j.model_name for j in self.jobs.values() if j.state != "failed" and j.spec.get("kind") != "tune"}
        if job.name and job.name in names:
            raise JobRefused(f"a job already makes model {job.name!r}")
        return idle

    def started(self, job_id: str, job: TrainJob, worker: str) -> Job:
        """A new job the worker accepted."""
        now = self.clock()
        j = Job(job_id, job.to_body(), worker, submitted_t=now, started_t=now)
        j.events.append({"t": now, "event": "started", "worker": worker})
        self.jobs[job_id] = j
        self._forget_old()
        return j

    def waiting(self) -> list[Job]:
        """Lost jobs, oldest first: each goes to the next worker free."""
        return sorted((j for j in self.jobs.values() if j.state == "lost"), key=lambda j: j.submitted_t)

    def resumed(self, job_id: str, worker: str) -> Job:
        j = self.jobs[job_id]
        j.state = check_transition(JOB_TRANSITIONS, j.state, JobState.RUNNING)
        j.worker, j.attempt, j.reason = worker, j.attempt + 1, ""
        j.resumed_from.append(j.checkpoint_timesteps if j.checkpoint else 0)
        j.started_t = self.clock()
        j.events.append({"t": j.started_t, "event": "resumed", "worker": worker, "from": j.resumed_from[-1]})
        return j

    def _running(self, job_id: str, attempt: int, worker: str) -> Job:
        j = self.jobs.get(job_id)
        if j is None:
            raise JobRefused(f"unknown job {job_id!r}")
        if j.state != "running" or j.attempt != attempt or j.worker != worker:
            raise JobRefused(f"job {job_id} attempt {attempt} is not running on {worker} "
                             f"(it is {j.state}, attempt {j.attempt}, on {j.worker})")
        return j

    def progress(self, job_id: str, worker: str, timesteps: int, point: dict | None) -> None:
        j = self.jobs.get(job_id)
        if j is None or j.worker != worker or j.state != "running":
            return  # telemetry from an old attempt, or of a job this board does not know: ignored
        j.timesteps = max(j.timesteps, timesteps)
        if point is not None and (not j.curve or j.curve[-1]["timesteps"] < point["timesteps"]):
            j.curve.append(point)
            if len(j.curve) > MAX_CURVE_POINTS:  # every other evaluation, counted back from the latest
                j.curve = j.curve[::-2][::-1]

    def checkpoint(self, job_id: str, attempt: int, worker: str, timesteps: int, blob: bytes) -> None:
        j = self._running(job_id, attempt, worker)
        if timesteps >= j.checkpoint_timesteps:
            j.checkpoint, j.checkpoint_timesteps = blob, timesteps

    def check_end(self, job_id: str, attempt: int, worker: str, state: str) -> Job:
        """The job a worker's end report is about (raises JobRefused, changing nothing)."""
        if state not in JOB_ENDS:
            raise JobRefused(f"a job ends {', '.join(JOB_ENDS)}, not {state!r}")
        return self._running(job_id, attempt, worker)

    def ended(self, job: Job, state: str, reason: str = "", model: str = "") -> None:
        job.model = model
        self._end(job, state, reason)

    def check_cancel(self, job_id: str) -> Job:
        j = self.jobs.get(job_id)
        if j is None:
            raise JobRefused(f"unknown job {job_id!r}; known: {', '.join(self.jobs) or 'none'}")
        if j.state not in ("running", "lost"):
            raise JobRefused(f"job {job_id} has ended ({j.state})")
        return j

    def cancel_waiting(self, job: Job, by: str) -> None:
        """A lost job, cancelled before it resumed: nothing runs it, so it ends here."""
        self._end(job, "cancelled", f"cancelled by {by} while waiting for a worker")

    def listing(self) -> list[JobSummary]:
        return [j.summary() for j in sorted(self.jobs.values(), key=lambda j: j.submitted_t)]

    def _end(self, job: Job, state: str, reason: str) -> None:
        job.state = check_transition(JOB_TRANSITIONS, job.state, state)
        job.reason, job.ended_t = reason, self.clock()
        job.checkpoint = b""  # nothing resumes an ended job
        job.events.append({"t": job.ended_t, "event": state, "reason": reason})

    def _job_on(self, worker: str) -> str:
        return next((j.job_id for j in self.jobs.values() if j.state == "running" and j.worker == worker), "nothing")

    def _forget_old(self) -> None:
        ended = sorted((j for j in self.jobs.values() if j.ended_t is not None), key=lambda j: j.ended_t)
        for j in ended[:max(len(ended) - KEPT_ENDED, 0)]:
            del self.jobs[j.job_id]
