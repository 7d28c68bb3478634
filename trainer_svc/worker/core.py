"""A training worker: takes one job at a time from the trainer's job board and trains it here.

It says what it is (`worker/at/<name>/state`: device, cores, idle or busy, the job and its
steps), trains in a thread of its own with `trainer_svc.train.train`, publishes the job's
progress after each held-out evaluation (`trainer/tm/progress`), sends each checkpoint to the
board (`trainer/cmd/checkpoint`) so that another worker can resume the job if this one is lost,
and ends each job with one report (`trainer/cmd/job_end`), a done job's weights and card with it.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from services.bus import BusError
from services.runtime import ServiceRuntime
from shared.protocol.messages import JobCheckpoint, JobEnd, JobRef, Reply, TrainingProgress, TrainJob, WorkerRun, WorkerState
from shared.paths import runs_dir
from shared.protocol.schema import SchemaError

log = logging.getLogger(__name__)
REPORT_TIMEOUT_S = 30.0  # the board's answer to a checkpoint or a job's end
REPORT_TRIES = 3


@dataclass
class RunningJob:
    job_id: str
    attempt: int
    job: TrainJob
    cancel: threading.Event
    thread: threading.Thread | None = None
    timesteps: int = 0


class WorkerService:
    def __init__(self, rt: ServiceRuntime, config):
        self.rt = rt
        self.name = rt.instance
        self.device = getattr(rt.args, "device", "cpu") or "cpu"
        if self.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise ValueError("--device cuda, but torch sees no GPU on this machine")
        self.threads = max(int(getattr(rt.args, "threads", 1) or 1), 1)
        self.runs = Path(getattr(rt.args, "runs", None) or runs_dir())
        self.cores = os.cpu_count() or 1
        self._lock = threading.Lock()
        self.job: RunningJob | None = None
        self.done_jobs = 0
        self._closing = False
        keys, w = rt.keys, rt.worker
        rt.bus.serve(keys.at("worker", self.name, "run"), self.on_run, w)
        rt.bus.serve(keys.at("worker", self.name, "cancel"), self.on_cancel, w)
        rt.bus.serve(keys.at("worker", self.name, "state"), lambda *_: self.worker_state(), w)

    # --- requests -----------------------------------------------------------------------------
    def worker_state(self) -> WorkerState:
        j = self.job
        return WorkerState(worker=self.name, host=socket.gethostname(), device=self.device, cores=self.cores,
                           busy=j is not None, job_id=j.job_id if j else "", timesteps=j.timesteps if j else 0,
                           total=j.job.timesteps if j else 0)

    def on_run(self, parts, env, run: WorkerRun) -> Reply:
        if not (env and env.src.startswith("trainer/")):
            return Reply(accepted=False, reason="jobs come from the trainer's job board (trainer/cmd/submit)")
        try:
            job = TrainJob.from_body(run.job)
        except (SchemaError, TypeError, ValueError) as exc:
            return Reply(accepted=False, reason=f"not a job this worker can run: {exc}")
        with self._lock:
            if self.job is not None:
                return Reply(accepted=False, reason=f"busy with job {self.job.job_id}")
            directory = self.runs / f"job-{run.job_id}" / f"attempt-{run.attempt}"
            try:
                directory.mkdir(parents=True, exist_ok=False)
                resume = None
                if run.checkpoint:
                    resume = directory / "resume.zip"
                    resume.write_bytes(run.checkpoint)
            except OSError as exc:
                return Reply(accepted=False, reason=f"cannot keep the run here: {exc}")
            running = RunningJob(run.job_id, run.attempt, job, threading.Event())
            running.thread = threading.Thread(target=self._train, args=(running, directory, resume),
                                              name=f"job-{run.job_id}", daemon=True)
            self.job = running
            running.thread.start()
        log.info("job %s attempt %d: %s, %d steps%s", run.job_id, run.attempt, job.policy, job.timesteps,
                 " (resumed from a checkpoint)" if run.checkpoint else "")
        return Reply(accepted=True, reason=f"job {run.job_id} runs on {self.name}")

    def on_cancel(self, parts, env, ref: JobRef) -> Reply:
        j = self.job
        if j is None or j.job_id != ref.job_id:
            return Reply(accepted=False, reason=f"job {ref.job_id} is not running here")
        j.cancel.set()
        return Reply(accepted=True, reason=f"job {ref.job_id} cancelled")

    # --- the job ----------------------------------------------------------------------------------
    def _train(self, j: RunningJob, directory: Path, resume: Path | None) -> None:
        from trainer_svc.train import TrainingCancelled, train

        t0 = time.monotonic()
        # Steps trained in this attempt, over its runs (a tune job's trials each count from 0; a resumed
        # job from its checkpoint's steps): the rate is this worker's own.
        last: dict[str, int] = {f"job-{j.job_id}": _checkpoint_steps(resume) if resume else 0}
        trained = [0]

        def publish(timesteps: int, result: dict | None, done: bool = False, run: str = "") -> None:
            run = run or f"job-{j.job_id}"
            j.timesteps = timesteps
            trained[0] += max(timesteps - last.get(run, 0), 0)
            last[run] = max(timesteps, last.get(run, 0))
            rate = trained[0] / max(time.monotonic() - t0, 1e-9)
            r = result or {}
            self.rt.bus.publish(self.rt.keys.tm("trainer", "progress"), TrainingProgress(
                run=run, policy=j.job.policy, timesteps=timesteps, total=j.job.timesteps,
                mae_deg=r.get("mae_deg"), max_deg=r.get("max_deg"), mean_reward=r.get("mean_reward"),
                efficiency=r.get("efficiency"), steps_per_s=rate, done=done, job_id=j.job_id, worker=self.name,
                median_mae_deg=r.get("median_mae_deg"), lost=r.get("lost"), episodes=r.get("episodes")))

        def checkpoint(timesteps: int, path: Path) -> None:
            r = self._report("checkpoint", JobCheckpoint(job_id=j.job_id, attempt=j.attempt, timesteps=timesteps,
                                                         blob=path.read_bytes()), tries=1)
            if isinstance(r, Reply) and not r.accepted and "is not running on" in r.reason:
                # The board took this worker for lost (a hang, a cut link) and gave the job to another:
                # training on would only waste this machine.
                log.warning("job %s: the board has moved it on (%s); stopping here", j.job_id, r.reason)
                j.cancel.set()

        def train_job() -> JobEnd:
            card = train(policy=j.job.policy, timesteps=j.job.timesteps, seed=j.job.seed, device=self.device,
                         eval_every=j.job.eval_every, out=directory / "model", run_dir=directory, progress=False,
                         threads=self.threads, on_eval=lambda steps, result: publish(steps, result),
                         overrides=j.job.overrides or None,
                         on_checkpoint=checkpoint, should_stop=j.cancel.is_set, resume=resume,
                         command=j.job.command or f"beamlock train --remote --policy {j.job.policy} "
                                                  f"--timesteps {j.job.timesteps} --seed {j.job.seed}")
            card["machine"] = f"worker {self.name}: {card['machine']}"
            publish(card["timesteps_done"], card["eval"], done=True)
            return JobEnd(job_id=j.job_id, attempt=j.attempt, state="done", card=card,
                          weights=(directory / "model" / "policy.pt").read_bytes())

        def tune_job() -> JobEnd:
            """Trials of the job's study until it has its complete ones (other workers' count too)."""
            import torch

            from trainer_svc import tune

            torch.set_num_threads(self.threads)
            job = j.job
            out = tune.tune(job.policy, None, job.storage, job.study, job.timesteps, prune_above=job.prune_above,
                            seed=job.seed, progress=lambda run, steps, total, result: publish(steps, result, run=run),
                            worker=self.name, until_complete=job.complete_trials, should_stop=j.cancel.is_set,
                            runs=directory)
            return JobEnd(job_id=j.job_id, attempt=j.attempt, state="done", card={"tune": out},
                          reason=f"study {out['study']}: {out['complete']} complete, {out['pruned']} pruned, "
                                 f"{out['failed']} failed")

        try:
            end = tune_job() if j.job.kind == "tune" else train_job()
        except TrainingCancelled as exc:
            end = JobEnd(job_id=j.job_id, attempt=j.attempt, state="cancelled", reason=str(exc))
        except Exception as exc:  # a job that cannot train: said to the board, the worker goes on
            log.exception("job %s failed", j.job_id)
            end = JobEnd(job_id=j.job_id, attempt=j.attempt, state="failed", reason=f"{type(exc).__name__}: {exc}")
        self._end(j, end)

    def _end(self, j: RunningJob, end: JobEnd) -> None:
        with self._lock:
            self.job = None
            self.done_jobs += 1
        if self._closing and end.state == "cancelled":
            # Stopped because this worker is shutting down, not by anyone's cancel: say nothing, and the
            # board, seeing the worker go, resumes the job elsewhere from its last checkpoint.
            log.info("job %s left to the board to resume (this worker is stopping)", j.job_id)
            return
        self._report("job_end", end, tries=REPORT_TRIES)
        log.info("job %s %s", j.job_id, end.state)

    def _report(self, verb: str, msg, tries: int):
        """The board's answer to a report (None if it never answered, after `tries` tries)."""
        for attempt in range(1, tries + 1):
            try:
                r = self.rt.bus.request(self.rt.keys.cmd("trainer", verb), msg, timeout=REPORT_TIMEOUT_S)
            except BusError as exc:
                log.warning("trainer/%s, try %d of %d: %s", verb, attempt, tries, exc)
                continue
            if not (isinstance(r, Reply) and r.accepted):
                log.warning("trainer/%s refused: %s", verb, getattr(r, "reason", r))
            return r
        return None

    def state(self) -> dict:
        w = self.worker_state()
        return w.to_body() | {"jobs_ended": self.done_jobs, "runs": str(self.runs),
                              "state": f"busy: job {w.job_id}" if w.busy else "idle"}  # `beamlock status`'s column

    def close(self) -> None:
        self._closing = True
        j = self.job
        if j is not None:
            j.cancel.set()  # ends at its next step; the board sees the worker go and resumes the job


def _checkpoint_steps(path: Path) -> int:
    """The timesteps a PPO checkpoint (SB3's zip) had trained; 0 if it does not say."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return int(json.loads(z.read("data")).get("num_timesteps", 0))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return 0


def build(rt: ServiceRuntime, config) -> WorkerService:
    return WorkerService(rt, config)
