"""trainer_svc on the bus: the model registry and the job board of the training workers.

The registry lists and hands out models (`trainer/query/models`, `trainer/query/model`) and takes
the model of every job that ends well.  The board (`trainer_svc/jobs.py`) hands each submitted
job to an idle worker (`worker/at/<name>/run`), keeps its latest checkpoint, and watches the
workers' liveliness tokens: a job whose worker goes is reported `lost` at once and resumed from
that checkpoint on the next worker that is free.
"""

from __future__ import annotations

import logging
import threading

from services.bus import BusError, Worker
from services.runtime import ServiceRuntime, new_id
from shared.protocol.messages import (JobAccepted, JobCheckpoint, JobEnd, JobList, JobRef, ModelBlob, ModelList,
                                      ModelQuery, ModelRegistered, Reply, TrainJob, TrainingProgress, WorkerRun,
                                      WorkerState)
from trainer_svc import jobs as jobmod
from trainer_svc.registry import ModelRegistry, RegistryError

log = logging.getLogger(__name__)
WORKER_TIMEOUT_S = 10.0  # a worker's answer to run, cancel or state
RETRY_S = 2.0            # lost jobs look for a free worker at least this often


class TrainerService:
    def __init__(self, rt: ServiceRuntime, config, registry: ModelRegistry | None = None):
        if registry is None:
            models = getattr(rt.args, "models", None)
            registry = ModelRegistry(models) if models else ModelRegistry()
        self.rt = rt
        self.registry = registry
        self.board = jobmod.JobBoard()
        self._closed = threading.Event()
        keys, w = rt.keys, rt.worker
        rt.bus.serve(keys.query("trainer", "models"), lambda *_: ModelList(models=self.registry.list()), w)
        rt.bus.serve(keys.query("trainer", "model"), self.on_model, w)
        rt.bus.serve(keys.cmd("trainer", "submit"), self.on_submit, w)
        rt.bus.serve(keys.cmd("trainer", "cancel"), self.on_cancel, w)
        rt.bus.serve(keys.query("trainer", "jobs"), lambda *_: JobList(jobs=self.board.listing()), w)
        rt.bus.serve(keys.cmd("trainer", "checkpoint"), self.on_checkpoint, w)
        rt.bus.serve(keys.cmd("trainer", "job_end"), self.on_job_end, w)
        rt.bus.subscribe(keys.tm("trainer", "progress"), self.on_progress, w)
        # The workers' own questions (a worker's state as it appears) go on a worker of their own, so a
        # slow worker never holds up the board's answers.
        self.asker = Worker("trainer-asker")
        rt.bus.watch_liveliness(keys.alive_of("worker"), self.on_worker_token, w)
        self._retry = threading.Thread(target=self._retry_loop, name="trainer-retry", daemon=True)
        self._retry.start()

    # --- the registry ------------------------------------------------------------------------
    def on_model(self, parts, env, q: ModelQuery):
        try:
            return ModelBlob(name=q.name, card=self.registry.card(q.name), weights=self.registry.weights(q.name))
        except RegistryError as exc:
            return Reply(accepted=False, reason=str(exc))

    # --- workers -------------------------------------------------------------------------------
    def on_worker_token(self, parts, alive: bool) -> None:
        name = parts.name
        if alive:
            self.asker.submit(lambda: self._learn_worker(name))
            return
        for job in self.board.worker_lost(name):
            log.warning("job %s: %s", job.job_id, job.reason)
        self._dispatch()

    def _learn_worker(self, name: str) -> None:
        try:
            st = self.rt.bus.request(self.rt.keys.at("worker", name, "state"), timeout=WORKER_TIMEOUT_S)
        except BusError as exc:
            log.warning("worker %s appeared but did not say its state: %s", name, exc)
            return
        if isinstance(st, WorkerState):
            self.rt.worker.submit(lambda: self._worker_up(st))

    def _worker_up(self, st: WorkerState) -> None:
        if st.busy and st.job_id not in self.board.jobs:
            log.warning("worker %s runs job %s, which this board does not know; it is left alone", st.worker,
                        st.job_id)
        self.board.worker_seen(jobmod.Worker(st.worker, st.host, st.device, st.cores))
        log.info("worker %s (%s, %d cores, %s) is up", st.worker, st.host, st.cores, st.device)
        self._dispatch()

    def _hand_to(self, worker: str, job_id: str, attempt: int, job: dict, checkpoint: bytes = b"") -> str | None:
        """Give one attempt of a job to one worker; None if it took it, else why not."""
        try:
            r = self.rt.bus.request(self.rt.keys.at("worker", worker, "run"),
                                    WorkerRun(job_id=job_id, attempt=attempt, job=job, checkpoint=checkpoint),
                                    timeout=WORKER_TIMEOUT_S)
        except BusError as exc:
            return f"{worker}: {exc}"
        if isinstance(r, Reply) and r.accepted:
            return None
        return f"{worker}: {getattr(r, 'reason', r)}"

    # --- jobs -----------------------------------------------------------------------------------
    def on_submit(self, parts, env, job: TrainJob) -> Reply:
        try:
            candidates = self.board.candidates(job)
        except jobmod.JobRefused as exc:
            return Reply(accepted=False, reason=str(exc))
        job_id = new_id()[:8]
        why = []
        for worker in candidates:
            refused = self._hand_to(worker, job_id, 1, job.to_body())
            if refused is None:
                self.board.started(job_id, job, worker)
                log.info("job %s (%s, %d steps) runs on %s", job_id, job.policy, job.timesteps, worker)
                return Reply(accepted=True, reason=f"job {job_id} runs on {worker}",
                             data=JobAccepted(job_id=job_id, worker=worker))
            why.append(refused)
        return Reply(accepted=False, reason="no worker took the job: " + "; ".join(why))

    def on_cancel(self, parts, env, ref: JobRef) -> Reply:
        try:
            job = self.board.check_cancel(ref.job_id)
        except jobmod.JobRefused as exc:
            return Reply(accepted=False, reason=str(exc))
        by = env.src if env else "?"
        if job.state == "lost":
            self.board.cancel_waiting(job, by)
            return Reply(accepted=True, reason=f"job {job.job_id} cancelled (it was waiting for a worker)")
        try:
            r = self.rt.bus.request(self.rt.keys.at("worker", job.worker, "cancel"), ref, timeout=WORKER_TIMEOUT_S)
        except BusError as exc:
            return Reply(accepted=False, reason=f"worker {job.worker} did not answer: {exc}")
        if not (isinstance(r, Reply) and r.accepted):
            return Reply(accepted=False, reason=f"worker {job.worker}: {getattr(r, 'reason', r)}")
        return Reply(accepted=True, reason=f"job {job.job_id} is being cancelled on {job.worker}")

    def on_progress(self, key, env, p: TrainingProgress) -> None:
        if not p.job_id:
            return
        point = None
        if p.mae_deg is not None:
            point = {"timesteps": p.timesteps, "mae_deg": p.mae_deg, "max_deg": p.max_deg,
                     "efficiency": p.efficiency, "steps_per_s": p.steps_per_s, "median_mae_deg": p.median_mae_deg,
                     "lost": p.lost, "episodes": p.episodes}
        self.board.progress(p.job_id, p.worker, p.timesteps, point)

    def on_checkpoint(self, parts, env, c: JobCheckpoint) -> Reply:
        try:
            self.board.checkpoint(c.job_id, c.attempt, _worker_of(env), c.timesteps, c.blob)
        except jobmod.JobRefused as exc:
            return Reply(accepted=False, reason=str(exc))
        return Reply(accepted=True, reason=f"checkpoint at {c.timesteps} kept")

    def on_job_end(self, parts, env, e: JobEnd) -> Reply:
        try:
            job = self.board.check_end(e.job_id, e.attempt, _worker_of(env), e.state)
        except jobmod.JobRefused as exc:
            return Reply(accepted=False, reason=str(exc))
        if e.state != "done" or job.spec.get("kind") == "tune":  # a tune job's trials are in its study
            self.board.ended(job, e.state, e.reason)
            self._dispatch()
            return Reply(accepted=True, reason=f"job {job.job_id} {e.state}")
        try:
            card = e.card | {"job": {"job_id": job.job_id, "worker": job.worker, "attempts": job.attempt,
                                     "resumed_from": job.resumed_from}}
            self.registry.register(job.model_name, card, e.weights)
        except RegistryError as exc:
            self.board.ended(job, "failed", str(exc))
            self._dispatch()
            return Reply(accepted=False, reason=str(exc))
        self.board.ended(job, "done", f"registered as {job.model_name}", job.model_name)
        log.info("job %s done: model %s registered", job.job_id, job.model_name)
        self._dispatch()
        return Reply(accepted=True, reason=f"registered as {job.model_name}", data=ModelRegistered(model=job.model_name))

    # --- lost jobs find new workers ----------------------------------------------------------
    def _dispatch(self) -> None:
        """Each lost job to the next idle worker (on the board's worker thread)."""
        for job in self.board.waiting():
            for worker in self.board.idle():
                refused = self._hand_to(worker, job.job_id, job.attempt + 1, job.spec, job.checkpoint)
                if refused is None:
                    self.board.resumed(job.job_id, worker)
                    log.info("job %s resumed on %s from %d steps", job.job_id, worker, job.resumed_from[-1])
                    break
                log.warning("job %s not resumed on %s", job.job_id, refused)
            else:
                return  # no worker took it: the later ones will not find one either

    def _retry_loop(self) -> None:
        while not self._closed.wait(RETRY_S):
            if self.board.waiting():
                self.rt.worker.submit(self._dispatch)

    def state(self) -> dict:
        running = sum(j.state == "running" for j in self.board.jobs.values())
        return {"models": self.registry.names(), "root": str(self.registry.root),
                "workers": sorted(self.board.workers), "jobs": {j.job_id: j.state for j in self.board.jobs.values()},
                "state": f"{len(self.board.workers)} workers, {running} jobs running"}  # `beamlock status`'s column

    def close(self) -> None:
        self._closed.set()
        self.asker.close()


def _worker_of(env) -> str:
    """The worker instance a request says it is from (its envelope's `worker/<instance>`)."""
    src = env.src if env else ""
    service, _, instance = src.partition("/")
    return instance if service == "worker" else ""


def build(rt: ServiceRuntime, config) -> TrainerService:
    return TrainerService(rt, config)
