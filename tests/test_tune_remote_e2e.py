"""One Optuna study on two workers (real processes, a real router) through Optuna's gRPC storage
proxy: a worker killed mid-trial has that trial failed by Optuna's heartbeat and retried, and the
study still ends with its full number of complete trials."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, SITE, Collector, wait_until
from services.bus import Bus
from shared.protocol.keys import Keys

pytestmark = pytest.mark.e2e
KEYS = Keys(SITE)
TRIALS = 4


@pytest.fixture
def two_workers(bench, tmp_path):
    bench.router()
    bench.service("trainer", "--models", str(tmp_path / "models"))
    workers = {name: bench.spawn(name, [sys.executable, "-m", "trainer_svc.worker", "--connect", bench.endpoint,
                                        "--site", SITE, "--instance", name, "--runs", str(tmp_path / name)])
               for name in ("t1", "t2")}
    bus = Bus(bench.client(), KEYS, "cli", "tune-test")
    wait_until(lambda: bus.request(KEYS.state("trainer")).state["workers"] == ["t1", "t2"], 60, "two workers")
    return bench, bus, workers


def test_a_study_on_two_workers_survives_a_killed_worker(two_workers, tmp_path):
    import optuna
    from optuna.trial import TrialState

    bench, bus, workers = two_workers
    trials = Collector(bus.transport, KEYS.tm("trainer", "progress"))
    env = dict(os.environ, BEAMLOCK_RUNS=str(tmp_path / "runs"))
    cli = subprocess.Popen([sys.executable, "-m", "beamlock", "tune", "--remote", "--workers", "2", "--policy", "rl",
                            "--trials", str(TRIALS), "--timesteps", "8192", "--study", "farm", "--json", "--quiet",
                            "--connect", bench.endpoint, "--site", SITE, "--proxy-host", "127.0.0.1"],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The first evaluation of a trial on t1: it is mid-trial (a trial is 8192 steps, one rollout of rl,
        # evaluated every 2048).
        first = trials.wait_for(lambda m: m.worker == "t1" and m.run.startswith("tune-farm-"), 180,
                                "a trial running on t1")
        workers["t1"].stop(signal.SIGKILL)
        killed_trial = int(first.run.split("-")[2])
        out, err = cli.communicate(timeout=600)
    finally:
        if cli.poll() is None:
            cli.kill()
        trials.close()
    assert cli.returncode == 0, out + err
    summary = json.loads(out.strip().splitlines()[-1])
    study = optuna.load_study(study_name="farm", storage=f"sqlite:///{tmp_path / 'runs' / 'tune' / 'farm.db'}")
    by_number = {t.number: t for t in study.trials}
    # The killed worker's trial was failed by Optuna's heartbeat (through the study server)...
    assert by_number[killed_trial].state == TrialState.FAIL, by_number[killed_trial]
    assert killed_trial in summary["stale_failed"]
    # ...and retried with the same parameters, by RetryFailedTrialCallback, on the other worker.
    retries = [t for t in study.trials if t.system_attrs.get("failed_trial") == killed_trial]
    assert len(retries) == 1 and retries[0].params == by_number[killed_trial].params
    assert retries[0].state in (TrialState.COMPLETE, TrialState.PRUNED)
    assert retries[0].user_attrs["worker"] == "t2"
    # The study has its full number of complete trials, and the CLI says so.
    complete = [t for t in study.trials if t.state == TrialState.COMPLETE]
    assert len(complete) >= TRIALS and summary["complete"] == len(complete)
    assert summary["best_mae_deg"] == pytest.approx(min(t.value for t in complete))
    assert set(summary["jobs"].values()) == {"done"}


def test_a_study_through_a_study_server_of_its_own(two_workers, tmp_path):
    """compose's way: the study server as a service (python -m trainer_svc.study), named with --storage."""
    from services.launcher import free_port

    bench, bus, workers = two_workers
    port = free_port()
    bench.spawn("study", [sys.executable, "-m", "trainer_svc.study", "--connect", bench.endpoint, "--site", SITE,
                          "--host", "127.0.0.1", "--port", str(port), "--db", str(tmp_path / "studies.db")])
    bench.wait_alive("study")
    p = subprocess.run([sys.executable, "-m", "beamlock", "tune", "--remote", "--workers", "2", "--policy", "rl",
                        "--trials", "2", "--timesteps", "8192", "--study", "ext", "--json", "--quiet",
                        "--storage", f"grpc://127.0.0.1:{port}", "--connect", bench.endpoint, "--site", SITE],
                       cwd=ROOT, env=dict(os.environ, BEAMLOCK_RUNS=str(tmp_path / "runs")), capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["complete"] >= 2 and set(summary["jobs"].values()) == {"done"}
    # The service holds the study (the CLI started no server of its own) and saw both workers.
    state = bus.request(KEYS.state("study")).state
    assert state["studies"]["ext"]["COMPLETE"] == summary["complete"]
    assert state["workers_alive"] == ["t1", "t2"] and state["url"] == f"grpc://127.0.0.1:{port}"
    assert not (tmp_path / "runs" / "tune" / "ext.db").exists()
