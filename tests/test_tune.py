"""Tuning: two worker processes on one Optuna study share its trials and prune on evaluation MAE."""

from __future__ import annotations

import os
import subprocess
import sys

import optuna
import pytest

from conftest import ROOT
from trainer_svc.tune import make_storage

pytestmark = pytest.mark.e2e  # worker and trainer processes, and a router


def test_two_workers_share_one_study_and_prune_on_mae(tmp_path):
    journal = tmp_path / "study.journal"
    argv = [sys.executable, "-m", "beamlock", "tune", "--policy", "rl-paper", "--study", "shared",
            "--storage", f"journal:{journal}", "--trials", "2", "--timesteps", "1024", "--prune-above", "0.5"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    workers = [subprocess.Popen(argv + ["--seed", str(k)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True) for k in (1, 2)]
    outputs = [w.communicate(timeout=240)[0] for w in workers]
    assert all(w.returncode == 0 for w in workers), outputs
    study = optuna.load_study(study_name="shared", storage=make_storage(f"journal:{journal}"))
    trials = study.trials
    assert len(trials) == 4 and len({t.number for t in trials}) == 4
    assert len({t.user_attrs["worker"] for t in trials}) == 2, "both workers' trials are in the one study"
    # An untrained tracker is degrees off: every trial was stopped at its first evaluation, on its MAE.
    assert all(t.state == optuna.trial.TrialState.PRUNED for t in trials)
    for t in trials:
        assert len(t.intermediate_values) == 1 and min(t.intermediate_values.values()) > 0.5


def test_training_progress_is_published_on_the_bus(bench, tmp_path):
    from conftest import SITE, Collector
    from shared.protocol.keys import Keys
    from shared.protocol.messages import TrainingProgress

    endpoint = bench.router()
    progress = Collector(bench.client(), Keys(SITE).tm("trainer", "progress"))
    p = subprocess.run([sys.executable, "-m", "beamlock", "train", "--policy", "rl-paper", "--timesteps", "2048",
                        "--eval-every", "1024", "--quiet", "--out", str(tmp_path / "m"), "--connect", endpoint,
                        "--site", SITE], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    done = progress.wait_for(lambda m: isinstance(m, TrainingProgress) and m.done, what="the final progress")
    evals = [m for m in progress.items if isinstance(m, TrainingProgress) and not m.done]
    assert [m.timesteps for m in evals] == [1024, 2048] and all(m.mae_deg > 0 for m in evals)
    assert done.total == 2048 and (tmp_path / "m" / "policy.pt").is_file()
    progress.close()
