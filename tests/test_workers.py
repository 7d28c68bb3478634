"""The job board on its own, and the trainer with two workers on the in-memory bus."""

from __future__ import annotations

import shutil

import pytest

from conftest import SITE, wait_until
from services import training
from services.bus import Bus
from services.control import ClientError
from shared.protocol.keys import Keys
from shared.protocol.messages import MAX_CURVE_POINTS, JobCheckpoint, JobEnd, JobList, Reply, TrainJob, WorkerRun
from shared.protocol.schema import MAX_PAYLOAD_BYTES, decode, encode
from trainer_svc import jobs as J
from trainer_svc.registry import MODELS

KEYS = Keys(SITE)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        self.t += 1.0
        return self.t


def board_with(*names):
    b = J.JobBoard(Clock())
    for n in names:
        b.worker_seen(J.Worker(n))
    return b


def job(**kw):
    return TrainJob(**({"policy": "rl", "timesteps": 1000} | kw))


def test_a_new_job_goes_only_to_an_idle_worker_or_is_refused():
    b = board_with("w1", "w2")
    assert b.candidates(job()) == ["w1", "w2"]
    b.started("j1", job(), "w1")
    assert b.candidates(job()) == ["w2"]
    with pytest.raises(J.JobRefused, match="worker 'w1' is busy with job j1"):
        b.candidates(job(worker="w1"))
    with pytest.raises(J.JobRefused, match="no worker 'w9'; known: w1, w2"):
        b.candidates(job(worker="w9"))
    b.started("j2", job(), "w2")
    with pytest.raises(J.JobRefused, match="no worker is free: w1 runs j1, w2 runs j2"):
        b.candidates(job())
    with pytest.raises(J.JobRefused, match="none is connected"):
        J.JobBoard().candidates(job())


def test_a_lost_workers_job_waits_and_resumes_from_its_last_checkpoint():
    b = board_with("w1", "w2")
    b.started("j1", job(timesteps=5000), "w1")
    b.started("j2", job(), "w2")
    b.checkpoint("j1", 1, "w1", 2048, b"ckpt-2048")
    b.checkpoint("j1", 1, "w1", 1024, b"older")  # an older one never replaces a newer
    b.progress("j1", "w1", 3000, {"timesteps": 3000, "mae_deg": 0.02})
    lost = b.worker_lost("w1")
    assert [j.job_id for j in lost] == ["j1"]
    j1 = b.jobs["j1"]
    assert j1.state == "lost" and "worker w1 lost at 3000 steps; resumes from 2048" in j1.reason
    assert b.waiting() == [j1] and b.idle() == []  # w2 is busy: j1 waits
    # A report from the lost attempt is refused, and changes nothing.
    with pytest.raises(J.JobRefused, match="not running on w1"):
        b.check_end("j1", 1, "w1", "done")
    with pytest.raises(J.JobRefused):
        b.checkpoint("j1", 1, "w1", 4096, b"late")
    assert j1.checkpoint == b"ckpt-2048"
    b.ended(b.check_end("j2", 1, "w2", "done"), "done", model="rl-j2")
    assert b.idle() == ["w2"]
    b.resumed("j1", "w2")
    assert (j1.state, j1.worker, j1.attempt, j1.resumed_from) == ("running", "w2", 2, [2048])
    assert [e["event"] for e in j1.events] == ["started", "lost", "resumed"]
    b.ended(b.check_end("j1", 2, "w2", "done"), "done", model="rl-j1")
    assert j1.checkpoint == b"" and j1.state == "done"


def test_the_boards_listing_stays_inside_a_payload_however_long_the_jobs_ran():
    # eval_every can be 1: a job's curve would grow with its steps, and one listing of the board
    # too large to decode would leave `beamlock jobs` and the page with nothing.
    b = board_with(*(f"w{i}" for i in range(J.KEPT_ENDED + 8)))
    for i in range(J.KEPT_ENDED + 8):
        b.started(f"j{i}", job(eval_every=1, timesteps=10_000), f"w{i}")
        for steps in range(1, 3 * MAX_CURVE_POINTS + 2):
            b.progress(f"j{i}", f"w{i}", steps, {"timesteps": steps, "mae_deg": 0.01, "max_deg": 0.02,
                                                 "efficiency": 0.97, "steps_per_s": 3000.0})
        if i < J.KEPT_ENDED:
            b.ended(b.check_end(f"j{i}", 1, f"w{i}", "done"), "done", model=f"m{i}")
    entries = b.listing()
    assert len(entries) == J.KEPT_ENDED + 8
    curve = entries[-1].curve
    assert MAX_CURVE_POINTS // 2 <= len(curve) <= MAX_CURVE_POINTS
    assert curve[-1].timesteps == 3 * MAX_CURVE_POINTS + 1  # the latest is kept, the older thinned
    assert all(a.timesteps < b.timesteps for a, b in zip(curve, curve[1:]))
    payload = encode(JobList(jobs=entries), src="trainer/x", seq=1, t=1.0)
    assert len(payload) < MAX_PAYLOAD_BYTES / 2
    assert decode(payload)[1].jobs == entries


def test_a_job_that_keeps_losing_workers_is_failed_for_good():
    b = board_with("w1")
    b.started("j1", job(), "w1")
    for attempt in range(2, J.MAX_ATTEMPTS + 1):
        b.worker_lost("w1")
        b.worker_seen(J.Worker("w1"))
        b.resumed("j1", "w1")
        assert b.jobs["j1"].attempt == attempt
    b.worker_lost("w1")
    assert b.jobs["j1"].state == "failed" and "given up" in b.jobs["j1"].reason
    assert b.waiting() == []


def test_cancel_and_end_reports_are_checked():
    b = board_with("w1")
    b.started("j1", job(), "w1")
    with pytest.raises(J.JobRefused, match="unknown job 'nope'"):
        b.check_cancel("nope")
    with pytest.raises(J.JobRefused, match="a job ends done, failed, cancelled, not 'running'"):
        b.check_end("j1", 1, "w1", "running")
    with pytest.raises(J.JobRefused, match="not running on w2"):
        b.check_end("j1", 1, "w2", "done")
    b.worker_lost("w1")
    b.cancel_waiting(b.check_cancel("j1"), "cli/me")
    assert b.jobs["j1"].state == "cancelled"
    with pytest.raises(J.JobRefused, match="has ended"):
        b.check_cancel("j1")


# =============================================================== on the in-memory bus

@pytest.fixture
def board(memory, tmp_path):
    from trainer_svc.worker.__main__ import SERVICE as WORKER

    models = tmp_path / "models"
    models.mkdir()
    shutil.copytree(MODELS / "rl-paper", models / "rl-paper")
    memory.service("trainer", "--models", str(models))
    for name in ("w1", "w2"):
        memory.running[name] = WORKER.start(["--site", SITE, "--instance", name, "--runs", str(tmp_path / name)],
                                            memory.hub.transport())
    bus = memory.bus("workers-test")
    wait_until(lambda: len(training.workers(bus, 0.3)) == 2, 10, "two workers")
    wait_until(lambda: bus.request(KEYS.state("trainer")).state["workers"] == ["w1", "w2"], 10, "the board's workers")
    return memory, bus, models


@pytest.mark.slow
def test_a_job_runs_on_one_worker_and_its_model_is_registered(board):
    memory, bus, models = board
    # One rollout of rl (32 envs x 256 steps), evaluated twice (SB3 trains whole rollouts: 2048 steps
    # asked for were 8192 trained, and evaluated eight times at every 1024).
    job_id, worker = training.submit(bus, job(timesteps=8192, eval_every=4096, name="tiny"))
    assert worker in ("w1", "w2")
    states = {w.worker: w for w in training.workers(bus, 0.5)}
    assert states[worker].busy and states[worker].job_id == job_id
    other = "w2" if worker == "w1" else "w1"
    assert not states[other].busy
    # The named worker is busy: refused, and nothing changes.
    with pytest.raises(ClientError, match=f"worker '{worker}' is busy with job {job_id}"):
        training.submit(bus, job(worker=worker))
    with pytest.raises(ClientError, match="a job already makes model 'tiny'"):
        training.submit(bus, job(name="tiny"))
    end = training.follow_job(bus, job_id, timeout_s=120)
    assert end.state == "done", end
    assert end.model == "tiny" and len(end.curve) >= 2 and end.curve[-1].mae_deg > 0
    # The held-out figure every command shows: the median over the episodes, and the episodes lost.
    last = end.curve[-1]
    assert last.episodes == 8 and 0 <= last.lost <= 8 and 0 < last.median_mae_deg <= last.max_deg
    from beamlock.training_cli import _job_row, _median_lost

    assert _job_row(end)[6:8] == (f"{last.median_mae_deg:.4f}", f"{last.lost}/8")
    assert training.held_out(last) == f"median MAE {last.median_mae_deg:.4f} deg, {last.lost}/8 episodes lost"
    card = training.models(bus)
    assert "tiny" in {m["name"] for m in card}
    tiny = next(m for m in card if m["name"] == "tiny")["eval"]
    assert tiny["episodes"] == 16 and _median_lost(tiny) == (f"{tiny['median_mae_deg']:.4f}", f"{tiny['lost']}/16")
    assert (models / "tiny" / "policy.pt").is_file()
    assert [j.job_id for j in training.jobs(bus)] == [job_id]


def test_reports_from_anyone_but_the_jobs_worker_are_refused(board):
    memory, bus, _ = board
    job_id, worker = training.submit(bus, job(timesteps=50_000, eval_every=50_000))
    forged_worker = Bus(memory.transport(), KEYS, "worker", "w9")
    for verb, msg in (("checkpoint", JobCheckpoint(job_id=job_id, attempt=1, timesteps=9, blob=b"x")),
                      ("job_end", JobEnd(job_id=job_id, attempt=1, state="done", weights=b"x"))):
        r = forged_worker.request(KEYS.cmd("trainer", verb), msg)
        assert isinstance(r, Reply) and not r.accepted and "not running on w9" in r.reason
    # Only the board hands out work: a run from anyone else is refused by the worker.
    r = bus.request(KEYS.at("worker", "w1", "run"), WorkerRun(job_id="x", attempt=1, job=job().to_body()))
    assert not r.accepted and "jobs come from the trainer's job board" in r.reason
    assert training.job(bus, job_id).state == "running"
    assert training.cancel(bus, job_id).startswith(f"job {job_id} is being cancelled")
    end = training.follow_job(bus, job_id, timeout_s=60)
    assert end.state == "cancelled" and "cancelled at" in end.reason
    assert "rl-" + job_id not in {m["name"] for m in training.models(bus)}
    forged_worker.close()


@pytest.mark.slow
def test_a_worker_shutting_down_leaves_its_job_to_be_resumed_not_cancelled(board):
    memory, bus, _ = board
    # Three rollouts of rl, checkpointed after each: the worker stops after the first, two are left.
    job_id, worker = training.submit(bus, job(timesteps=3 * 8192, eval_every=8192))
    wait_until(lambda: training.job(bus, job_id).checkpoint_timesteps > 0, 120, "a first checkpoint")
    memory.stop(worker)  # SIGTERM's path: the core closes, then its token goes
    end = training.follow_job(bus, job_id, timeout_s=180)
    assert end.state == "done" and end.attempt == 2 and end.worker != worker, end
    assert [e.event for e in end.events] == ["started", "lost", "resumed", "done"]
