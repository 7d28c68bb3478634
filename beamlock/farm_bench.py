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

import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

SITE = "farm-bench"
ROOT = Path(__file__).resolve().parents[1]


class _Farm:
    def __init__(self, workers: int):
        from services.launcher import free_port

        self.dir = Path(tempfile.mkdtemp(prefix="beamlock-farm-"))
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.procs: dict[str, subprocess.Popen] = {}
        env = dict(os.environ, BEAMLOCK_RUNS=str(self.dir / "runs"), BEAMLOCK_LOGS=str(self.dir / "logs"))
        self.env = env
        self._spawn("router", ["-m", "services.router", "--listen", self.endpoint])
        self._wait_port()
        self._spawn("trainer", ["-m", "trainer_svc", "--connect", self.endpoint, "--site", SITE,
                                "--models", str(self.dir / "models")])
        for i in range(workers):
            self.worker(f"bench-w{i + 1}")

    def _spawn(self, name: str, argv: list[str]) -> None:
        log = open(self.dir / f"{name}.log", "w")
        self.procs[name] = subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=self.env, stdout=log,
                                            stderr=subprocess.STDOUT)

    def worker(self, name: str) -> None:
        self._spawn(name, ["-m", "trainer_svc.worker", "--connect", self.endpoint, "--site", SITE, "--instance", name,
                           "--runs", str(self.dir / name)])

    def _wait_port(self, timeout_s: float = 20.0) -> None:
        from services.launcher import parse_endpoint, port_open

        host, port = parse_endpoint(self.endpoint)
        deadline = time.monotonic() + timeout_s
        while not port_open(host, port):
            if time.monotonic() > deadline:
                raise RuntimeError(f"the farm's router did not open {self.endpoint} in {timeout_s:g} s")
            time.sleep(0.05)

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(self.dir, ignore_errors=True)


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
    from services.bus import Bus
    from services.control import ClientError
    from shared.keys import Keys
    from shared.messages import ModelBlob, ModelQuery, TrainingProgress, TrainJob
    from shared.schema import decode

    farm = _Farm(workers)
    session = None
    try:
        session = connect(farm.endpoint)
        keys = Keys(SITE)
        bus = Bus(session, keys, "cli", "farm-bench")
        names = [f"bench-w{i + 1}" for i in range(workers)]
        _wait(lambda: bus.request(keys.state("trainer")).state["workers"] == names, 90, "the workers up")
        done_at: dict[str, float] = {}
        lock = threading.Lock()

        def on_progress(_key, payload):
            try:
                _, m = decode(payload)
            except Exception:
                return
            if isinstance(m, TrainingProgress) and m.done and m.job_id:
                with lock:
                    done_at.setdefault(m.job_id, time.monotonic())

        sub = session.declare_subscriber(keys.tm("trainer", "progress"), lambda s: on_progress(s.key_expr,
                                                                                                  s.payload.to_bytes()))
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
            if end["state"] != "done":
                raise RuntimeError(f"job {job_id} {end['state']}: {end['reason']}")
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
            _wait(lambda: training.job(bus, job_id)["checkpoint_timesteps"] > 0, 300, "a first checkpoint")
            t_sig = time.time()
            farm.procs[victim].send_signal(sig)

            def lost():
                return next((e for e in training.job(bus, job_id)["events"] if e["event"] == "lost"), None)

            event = _wait(lost, 60, f"the {how} worker's job reported")
            noticed[how] = event["t"] - t_sig
            training.cancel(bus, job_id)
            farm.procs[victim].kill()
            replacement = f"{victim}-again"
            farm.worker(replacement)
            _wait(lambda: replacement in bus.request(keys.state("trainer")).state["workers"], 90, "a new worker")
            progress(f"farm-bench: a {how} worker's job reported failed after {noticed[how]:.2f} s")
        sub.undeclare()
        bus.close()
        return {"workers": workers, "jobs": jobs, "wall_s": wall, "jobs_per_min": 60 * jobs / wall,
                "submit_accept_s": {"median": statistics.median(accept_s), "max": max(accept_s)},
                "job_end_to_model_s": {"median": statistics.median(handoff_s), "max": max(handoff_s)},
                "lost_worker_noticed_s": noticed,
                "job": "rl, one PPO rollout (8192 steps of 32 envs) and the final evaluation"}
    finally:
        if session is not None:
            session.close()
        farm.close()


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
