"""Training workers as real processes on a real router: a job from the CLI runs on one of two
workers and streams its progress; its model is registered and put on a running session between
steps; a worker killed mid-job has its job reported lost and resumed on the other worker."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, SITE, Collector, scenario_file, wait_until
from services import training
from services.bus import Bus
from services.control import start_track
from shared.protocol.keys import Keys
from shared.protocol.messages import Command, TrainJob
from shared.scenario import load_scenario
from trainer_svc.registry import MODELS

pytestmark = pytest.mark.e2e
KEYS = Keys(SITE)
LOST: set[str] = set()  # workers a test has killed or hung
# A lost worker's job: three rollouts of rl (8192 steps each), checkpointed after each.  The worker is
# lost after the first; the job is then resumed for the other two, and a hung worker, woken, reaches
# its next checkpoint (the second) before the job's end, finds the job moved on and stops.
LOST_JOB_STEPS = 3 * 8192


@pytest.fixture(scope="module")
def farm(module_bench, tmp_path_factory):
    b = module_bench
    tmp = tmp_path_factory.mktemp("farm")
    models = tmp / "models"
    models.mkdir()
    for name in ("rl", "rl-paper"):
        shutil.copytree(MODELS / name, models / name)
    b.router()
    b.service("trainer", "--models", str(models))
    workers = {}
    for name in ("w1", "w2"):
        workers[name] = b.spawn(name, [sys.executable, "-m", "trainer_svc.worker", "--connect", b.endpoint,
                                       "--site", SITE, "--instance", name, "--runs", str(tmp / name)])
    bus = Bus(b.client(), KEYS, "cli", "farm-test")

    def both_known():
        for p in workers.values():
            assert p.popen.poll() is None, p.output()
        return bus.request(KEYS.state("trainer")).state["workers"] == ["w1", "w2"]

    wait_until(both_known, 60, "the board to know both workers")
    return b, bus, workers, models, tmp


def beamlock(b, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "beamlock", *args, "--connect", b.endpoint, "--site", SITE],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_a_job_from_the_cli_runs_streams_registers_and_reaches_a_running_session(farm):
    b, bus, workers, models, tmp = farm
    progress = Collector(bus.transport, KEYS.tm("trainer", "progress"))
    listed = beamlock(b, "workers", "--json")
    assert listed.returncode == 0, listed.stderr
    assert {w["worker"]: w["busy"] for w in json.loads(listed.stdout)} == {"w1": False, "w2": False}

    t0 = time.monotonic()
    # One rollout of rl (32 envs x 256 steps), evaluated twice on held-out seeds: each evaluation
    # costs about as much as the rollout, so not four times (SB3 trains whole rollouts: 4096 steps
    # asked for were 8192 trained, evaluated at every 2048).
    p = beamlock(b, "train", "--remote", "--policy", "rl", "--timesteps", "8192", "--eval-every", "4096",
                 "--name", "farm-rl")
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stdout + p.stderr
    assert "model farm-rl registered" in p.stdout
    job_id = p.stdout.split()[1].rstrip(":")
    # It ran on one worker and streamed its held-out evaluations there.
    progress.wait_for(lambda m: m.job_id == job_id and m.done, 10, "the job's last progress")
    mine = [m for m in progress.items if m.job_id == job_id]
    assert mine and len({m.worker for m in mine}) == 1 and mine[0].worker in ("w1", "w2")
    evals = [m for m in mine if m.mae_deg is not None]
    assert evals and all(m.efficiency is not None and m.steps_per_s > 0 for m in evals)
    assert len(evals) >= 2 and mine[-1].done and mine[-1].timesteps >= 8192
    card = json.loads((models / "farm-rl" / "card.json").read_text())
    assert card["job"]["job_id"] == job_id and card["job"]["worker"] == mine[0].worker
    assert card["env"]["mode"] == "scheduled" and card["eval"]["mae_deg"] > 0
    listing = beamlock(b, "model", "list", "--json")
    assert "farm-rl" in {m["name"] for m in json.loads(listing.stdout)}
    print(f"\njob {job_id}: submitted to registered in {wall:.1f} s (the CLI's wall time)")

    # The rest of the stack, and a session that runs rl with the shipped model...
    b.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris", "agent"):
        b.service(name)
    path = scenario_file(tmp, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T01:00:00+07:00"})
    steps = Collector(bus.transport, KEYS.tm("agent", "step"))
    start_track(bus, load_scenario(path), "rl", 1, "farm-session")
    steps.wait_for(lambda m: m.session_id == "farm-session" and m.step >= 3, timeout=60, what="three steps")
    # ...refuses a model of another kind, saying why, and keeps its own...
    refused = beamlock(b, "model", "use", "rl-paper")
    assert refused.returncode == 2 and "trained in the env's 'paper' mode" in refused.stderr, refused.stderr
    assert bus.request(KEYS.state("agent")).state["model"] == ""
    # ...and takes the new one between steps, and goes on.
    used = beamlock(b, "model", "use", "farm-rl")
    assert used.returncode == 0, used.stderr
    assert bus.request(KEYS.state("agent")).state["model"] == "registry:farm-rl"
    n = max(m.step for m in steps.items if m.session_id == "farm-session")
    steps.wait_for(lambda m: m.session_id == "farm-session" and m.step >= n + 3, timeout=60, what="more steps")
    bus.request(KEYS.cmd("agent", "stop"), Command(commander=bus.src))
    steps.close()
    progress.close()


def _spawn_worker(b, workers, tmp, name):
    workers[name] = b.spawn(name, [sys.executable, "-m", "trainer_svc.worker", "--connect", b.endpoint,
                                   "--site", SITE, "--instance", name, "--runs", str(tmp / name)])


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "hung"])
def test_a_lost_workers_job_is_reported_and_resumed_on_another(farm, sig):
    b, bus, workers, models, tmp = farm
    # Two live workers: the earlier case's victim is replaced.
    live = [n for n, p in workers.items() if p.popen.poll() is None and n not in LOST]
    for i in range(2 - len(live)):
        _spawn_worker(b, workers, tmp, f"w-{sig.name.lower()}-{i}")
    wait_until(lambda: len(bus.request(KEYS.state("trainer")).state["workers"]) >= 2, 60, "two workers")
    wait_until(lambda: all(not w.busy for w in training.workers(bus, 0.5)), 60, "idle workers")
    name = f"farm-resumed-{sig.name.lower()}"
    job_id, victim = training.submit(bus, TrainJob(policy="rl", timesteps=LOST_JOB_STEPS, eval_every=8192, name=name))
    wait_until(lambda: training.job(bus, job_id).checkpoint_timesteps >= 8192, 120, "a first checkpoint")
    at_kill = training.job(bus, job_id)
    assert at_kill.state == "running" and at_kill.timesteps < LOST_JOB_STEPS
    killed = time.time()  # the board's events carry its wall clock (the same machine's)
    LOST.add(victim)
    if sig == signal.SIGKILL:
        workers[victim].stop(signal.SIGKILL)
    else:
        workers[victim].popen.send_signal(sig)  # hung: its socket stays open, its lease lapses

    def lost_event():
        return next((e for e in training.job(bus, job_id).events if e.event == "lost"), None)

    wait_until(lost_event, 30, "the job reported lost")
    lost = lost_event()
    noticed = lost.t - killed
    assert 0 <= noticed < 30 and f"attempt 1 failed: worker {victim} lost" in lost.reason, lost
    end = training.follow_job(bus, job_id, timeout_s=300)
    assert end.state == "done", end
    assert end.worker != victim and end.attempt == 2
    assert len(end.resumed_from) == 1 and at_kill.checkpoint_timesteps <= end.resumed_from[0] < LOST_JOB_STEPS
    card = json.loads((models / name / "card.json").read_text())
    assert card["resumed_from"] == end.resumed_from[0] and card["job"]["attempts"] == 2
    assert card["timesteps_done"] >= LOST_JOB_STEPS
    print(f"\nworker {victim} {'killed' if sig == signal.SIGKILL else 'hung'}: its job reported lost after "
          f"{noticed:.1f} s, resumed on {end.worker} from {end.resumed_from[0]} steps")
    if sig != signal.SIGKILL:
        # Woken, the hung worker finds its job moved on at its next checkpoint and stops training.
        workers[victim].popen.send_signal(signal.SIGCONT)
        wait_until(lambda: "stopping here" in workers[victim].output(), 60, "the woken worker to stop its job")
        workers[victim].stop(signal.SIGKILL)


def test_the_launcher_starts_training_workers_with_the_stack(tmp_path):
    """`beamlock up --workers N`'s part: the supervisor starts N workers beside the trainer, and stops them."""
    from services.launcher import Supervisor, free_port

    sup = Supervisor(endpoint=f"tcp/127.0.0.1:{free_port()}", site=SITE, services=("trainer",), workers=2,
                     log_dir=tmp_path / "logs", worker_runs=tmp_path / "runs",
                     service_args={"trainer": ["--models", str(tmp_path / "models")]})
    sup.start()
    try:
        from beamlock.client import connect

        session = connect(sup.endpoint)
        bus = Bus(session, KEYS, "cli", "launcher-test")
        wait_until(lambda: _known(bus) == ["local-worker-1", "local-worker-2"], 60, "the board to know both workers")
        assert sorted(w.worker for w in training.workers(bus, 1.0)) == ["local-worker-1", "local-worker-2"]
        # `beamlock status` lists both workers with their own state (before: both answer on worker/state,
        # zenoh kept one reply, and the other was a row of `?`).
        r = subprocess.run([sys.executable, "-m", "beamlock", "status", "--connect", sup.endpoint, "--site", SITE,
                            "--json"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        rows = [row for row in json.loads(r.stdout) if row["service"] == "worker"]
        assert sorted(row["instance"] for row in rows) == ["local-worker-1", "local-worker-2"], r.stdout
        pids = {c.name: c.proc.pid for c in sup.children}
        assert all(row["pid"] == str(pids[row["instance"]]) and row["host"] != "?" for row in rows), rows
        bus.close()
        session.close()
    finally:
        sup.stop()
    assert all(c.proc.poll() is not None for c in sup.children)


def _known(bus) -> list[str]:
    from services.bus import BusError

    try:
        return bus.request(KEYS.state("trainer"), timeout=2.0).state["workers"]
    except BusError:
        return []
