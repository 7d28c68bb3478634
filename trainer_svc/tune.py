"""Distributed hyperparameter tuning with Optuna: a study in shared storage, any number of workers.

Each trial trains a policy briefly with sampled PPO and environment parameters and
reports its held-out MAE (degrees) at each evaluation; the pruner stops trials that
do worse than the median of earlier ones at the same step (or, with --prune-above,
whose MAE exceeds a bound).  Workers on other machines run the same command with the
same --storage and --study and join the study.

Storage: a path or journal:PATH (Optuna's journal file, the default, for one machine
or a shared filesystem), any RDB URL (sqlite:///file.db, postgresql://...), or
grpc://HOST:PORT for Optuna's gRPC storage proxy.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

from shared.paths import models_dir, runs_dir
from trainer_svc.train import load_hyperparams, train


def make_storage(url: str):
    import optuna

    if url.startswith("grpc://"):
        from optuna.storages import GrpcStorageProxy

        host, _, port = url[len("grpc://"):].rpartition(":")
        return GrpcStorageProxy(host=host, port=int(port))
    if "://" in url:
        return optuna.storages.RDBStorage(url)
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    path = Path(url[len("journal:"):] if url.startswith("journal:") else url)
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


def sample_params(trial, policy: str) -> dict:
    """The sampler per policy: PPO and environment parameters as hyperparams.yaml overrides."""
    p = {
        "gamma": trial.suggest_float("gamma", 0.8, 0.995),
        "gae_lambda": trial.suggest_float("gae_lambda", 0.8, 0.99),
        "clip_range": trial.suggest_float("clip_range", 0.1, 0.7),
        "n_epochs": trial.suggest_int("n_epochs", 3, 10),
    }
    if policy == "rl-paper":
        lr0 = trial.suggest_float("lr_initial", 1e-5, 1e-3, log=True)
        p["learning_rate"] = {"schedule": "cosine", "initial": lr0, "final": lr0 * 5.4e-4}
    else:
        p["learning_rate"] = trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True)
    if policy == "rl":  # the scheduler's reach over conscan's radius and its cost of not scanning
        p["env"] = {"radius_scale_max": trial.suggest_float("radius_scale_max", 1.2, 3.0),
                    "skip_scale_max": trial.suggest_float("skip_scale_max", 2.0, 30.0, log=True)}
    elif policy == "rl-fit":
        p["env"] = {"residual_deg": trial.suggest_float("residual_deg", 0.01, 0.1, log=True)}
    return p


class Pruned(Exception):
    pass


def tune(policy: str, trials: int | None, storage: str, study_name: str, timesteps: int, evals: int = 4,
         prune_above: float | None = None, seed: int | None = None, progress=None, worker: str | None = None,
         until_complete: int | None = None, should_stop=None, runs: Path | None = None) -> dict:
    """progress(run, steps, total, result): called after each evaluation (the bus publisher).

    trials: the trials this process runs (None: no limit of its own); until_complete: stop once the
    study has that many complete trials, counting every process's (a study shared by workers: it
    ends with its full number, whoever ran them; a process that joins a finished study runs none);
    worker: the name each trial records as its `worker` attribute (default <host>-<pid>; the study
    server keeps Optuna's heartbeat for the trials of live workers by it); should_stop(): polled
    during training, True ends the run (train.TrainingCancelled); runs: where the trials' runs go
    (default runs/)."""
    import optuna
    from optuna.study import MaxTrialsCallback
    from optuna.trial import TrialState

    load_hyperparams(policy)  # an unknown policy fails here, before any study is touched
    pruner = optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0)
    study = optuna.create_study(study_name=study_name, storage=make_storage(storage), direction="minimize",
                                load_if_exists=True, pruner=pruner, sampler=optuna.samplers.TPESampler(seed=seed))
    worker = worker or f"{socket.gethostname()}-{os.getpid()}"

    def objective(trial) -> float:
        params = sample_params(trial, policy)
        trial.set_user_attr("worker", worker)
        trial.set_user_attr("params", params)

        run = f"tune-{study_name}-{trial.number}-{worker}"

        def report(steps: int, result: dict) -> None:
            if progress is not None:
                progress(run, steps, timesteps, result)
            trial.report(result["mae_deg"], steps)
            if trial.should_prune() or (prune_above is not None and result["mae_deg"] > prune_above):
                raise Pruned()

        try:
            card = train(policy, timesteps=timesteps, seed=trial.number, eval_every=max(1, timesteps // evals),
                         run_name=run, progress=False, overrides=params, on_eval=report, eval_envs=4,
                         should_stop=should_stop, run_dir=Path(runs) / run if runs else None)
        except Pruned:
            raise optuna.TrialPruned() from None
        return card["eval"]["mae_deg"]

    def complete() -> int:
        return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    callbacks = []
    if until_complete is not None:
        callbacks.append(MaxTrialsCallback(until_complete, states=(TrialState.COMPLETE,)))
    if until_complete is None or complete() < until_complete:
        # TrainingCancelled (a cancelled job) is not caught: the trial is marked failed and the run ends.
        study.optimize(objective, n_trials=trials, callbacks=callbacks, catch=())
    return summary(study)


def summary(study) -> dict:
    states = [t.state.name for t in study.trials]
    best = study.best_trial if any(s == "COMPLETE" for s in states) else None
    return {"study": study.study_name, "trials": len(states), "complete": states.count("COMPLETE"),
            "pruned": states.count("PRUNED"), "failed": states.count("FAIL"),
            "best_mae_deg": best.value if best else None,
            "best_params": best.user_attrs.get("params") if best else None}


def train_best(policy: str, storage: str, study_name: str, timesteps: int, name: str) -> dict:
    """Train the best trial's configuration at full length and register it as models/<name>/ (its card
    keeps the tuned env, e.g. residual_deg, which the agent then runs it with)."""
    import optuna

    study = optuna.load_study(study_name=study_name, storage=make_storage(storage))
    params = study.best_trial.user_attrs["params"]
    return train(policy, timesteps=timesteps, overrides=params, out=models_dir() / name, progress=True)


def default_storage(study_name: str) -> str:
    return f"journal:{runs_dir() / 'tune' / (study_name + '.journal')}"
