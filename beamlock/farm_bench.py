"""`beamlock bench --farm`: the training farm's figures, measured on a farm it starts here.

A router, the trainer (registry and job board) and two workers as processes on 127.0.0.1:
- jobs per minute: the shortest jobs there are (one PPO rollout of `rl`, then the final
  evaluation) submitted whenever a worker is free, and how long a submit takes to be accepted;
- job end to a usable model: from a job's last progress message (`done`, sent just before the
  worker reports the end) to the first successful fetch of its model from the registry, which
  is what the agent does for `beamlock model use`;
- the time to notice a lost worker: a busy worker killed (SIGKILL: its link closes) and one hung
  (SIGSTOP: its lease lapses), each until the board reports its job's attempt failed.
"""

from __future__ import annotations

import shutil
import signal
import statistics
import tempfile
import threading
import time
from pathlib import Path

SITE = "farm-bench"


def _start_farm(directory: Path, workers: int):
    """A router, the trainer and `workers` workers, as `beamlock up --workers` starts them (services/launcher.py)."""
    from services.launcher import Supervisor, free_port

    sup = Supervisor(endpoint=f"tcp/127.0.0.1:{free_port()}", site=SITE, services=("trainer",), workers=workers,
                     log_dir=directory / "logs", worker_runs=directory / "runs",
                     service_args={"trainer": ["--models", str(directory / "models")]})
    sup.start()
    return sup


def _wait(pred, timeout_s: float, what: str):
    """pred() until true (a bus error or a board that does not answer yet counts as false)."""
    from services.bus import BusError
    from services.control import ClientError

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            v = pred()
        except (BusError, ClientError):
            v = None
        if v:
            return v
        time.sleep(0.02)
    raise RuntimeError(f"{what}: not within {timeout_s:g} s")


def run(jobs: int = 8, workers: int = 2, progress=print) -> dict:
    from beamlock.client import connect
    from services import training
    from services.bus import Bus, InlineWorker
    from services.control import ClientError
    from shared.protocol.keys import Keys
    from shared.protocol.messages import ModelBlob, ModelQuery, TrainingProgress, TrainJob

    directory = Path(tempfile.mkdtemp(prefix="beamlock-farm-"))
    farm = _start_farm(directory, workers)
    session = None
    try:
        session = connect(farm.endpoint)
        keys = Keys(SITE)
        bus = Bus(session, keys, "cli", "farm-bench")
        names = [f"local-worker-{i + 1}" for i in range(workers)]
        _wait(lambda: bus.request(keys.state("trainer")).state["workers"] == names, 90, "the workers up")
        done_at: dict[str, float] = {}
        lock = threading.Lock()

        def on_progress(_key, _env, m: TrainingProgress) -> None:
            if m.done and m.job_id:
                with lock:
                    done_at.setdefault(m.job_id, time.monotonic())

        bus.subscribe(keys.tm("trainer", "progress"), on_progress, InlineWorker())
        # --- jobs per minute, and job end to a usable model -------------------------------
        progress(f"farm-bench: {jobs} one-rollout rl jobs on {workers} workers")
        accept_s, handoff_s, submitted = [], [], []
        t0 = time.monotonic()
        while len(submitted) < jobs:
            job = TrainJob(policy="rl", timesteps=1, eval_every=1_000_000, name=f"bench-{len(submitted)}")
            t = time.monotonic()
            try:
                job_id, _ = training.submit(bus, job)
            except ClientError as exc:
                if "no worker is free" not in str(exc):
                    raise
                time.sleep(0.05)
                continue
            accept_s.append(time.monotonic() - t)
            submitted.append((job_id, job.name))
        for job_id, name in submitted:
            end = training.follow_job(bus, job_id, timeout_s=600)
            if end.state != "done":
                raise RuntimeError(f"job {job_id} {end.state}: {end.reason}")
        wall = time.monotonic() - t0
        progress(f"farm-bench: {jobs} jobs in {wall:.1f} s")
        # Job end to a usable model, one job at a time: polled for its model from its last progress on.
        for i in range(3):
            name = f"bench-live-{i}"
            job_id, _ = training.submit(bus, TrainJob(policy="rl", timesteps=1, eval_every=1_000_000, name=name))
            _wait(lambda: job_id in done_at, 300, "the job's last progress")
            while not isinstance(bus.request(keys.query("trainer", "model"), ModelQuery(name=name), timeout=10.0),
                                 ModelBlob):
                time.sleep(0.005)
            handoff_s.append(time.monotonic() - done_at[job_id])
            training.follow_job(bus, job_id, timeout_s=60)
        # --- a lost worker: killed, and hung ------------------------------------------------
        noticed = {}
        for how, sig in (("killed", signal.SIGKILL), ("hung", signal.SIGSTOP)):
            _wait(lambda: all(not w.busy for w in training.workers(bus, 0.5)), 120, "idle workers")
            job_id, victim = training.submit(bus, TrainJob(policy="rl", timesteps=50 * 8192, eval_every=8192))
            _wait(lambda: training.job(bus, job_id).checkpoint_timesteps > 0, 300, "a first checkpoint")
            proc = next(c.proc for c in farm.children if c.name == victim)
            t_sig = time.time()
            proc.send_signal(sig)

            def lost():
                return next((e for e in training.job(bus, job_id).events if e.event == "lost"), None)

            event = _wait(lost, 60, f"the {how} worker's job reported")
            noticed[how] = event.t - t_sig
            training.cancel(bus, job_id)
            proc.kill()
            proc.wait()

            def restarted() -> bool:
                farm.poll()  # the supervisor restarts it under its own name (after its back-off), as `up` does
                return victim in bus.request(keys.state("trainer")).state["workers"]

            _wait(restarted, 90, "the worker restarted")
            progress(f"farm-bench: a {how} worker's job reported failed after {noticed[how]:.2f} s")
        bus.close()
        return {"workers": workers, "jobs": jobs, "wall_s": wall, "jobs_per_min": 60 * jobs / wall,
                "submit_accept_s": {"median": statistics.median(accept_s), "max": max(accept_s)},
                "job_end_to_model_s": {"median": statistics.median(handoff_s), "max": max(handoff_s)},
                "lost_worker_noticed_s": noticed,
                "job": "rl, one PPO rollout (8192 steps of 32 envs) and the final evaluation"}
    finally:
        if session is not None:
            session.close()
        farm.stop()
        shutil.rmtree(directory, ignore_errors=True)


def format_result(r: dict) -> str:
    return "\n".join([
        f"training farm: {r['workers']} workers on this machine, {r['jobs']} jobs ({r['job']})",
        f"  jobs per minute           {r['jobs_per_min']:.1f}  ({r['jobs']} in {r['wall_s']:.1f} s)",
        f"  submit to accepted        median {r['submit_accept_s']['median'] * 1000:.0f} ms, "
        f"max {r['submit_accept_s']['max'] * 1000:.0f} ms",
        f"  job end to usable model   median {r['job_end_to_model_s']['median'] * 1000:.0f} ms, max "
        f"{r['job_end_to_model_s']['max'] * 1000:.0f} ms (the job's last progress to its model fetched from the registry)",
        f"  lost worker noticed       killed {r['lost_worker_noticed_s']['killed']:.2f} s, "
        f"hung {r['lost_worker_noticed_s']['hung']:.2f} s",
    ])
