"""Training: PPO on the batched environment, evaluated in degrees, saved with its card.

The card carries the env config the model was trained with ("env"): the agent rebuilds the
model's codec (shared/codec.py) from it, so the model runs at the scale it learned."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import platform
import shlex
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import yaml

from shared.paths import runs_dir

HYPERPARAMS = Path(__file__).with_name("hyperparams.yaml")
EVAL_SEED = 10_000  # held out: training seeds are below it


def cosine_schedule(initial: float, final: float):
    """lr(p) with p the progress remaining (1 -> 0): initial at the start, final at the end."""

    def lr(progress_remaining: float) -> float:
        return final + 0.5 * (initial - final) * (1 + math.cos(math.pi * (1 - progress_remaining)))

    return lr


def load_hyperparams(policy: str) -> dict:
    table = yaml.safe_load(HYPERPARAMS.read_text())
    if policy not in table:
        raise ValueError(f"no hyperparameters for {policy!r} in {HYPERPARAMS}; known: {', '.join(table)}")
    return dict(table[policy])


def evaluate(policy, n_envs: int = 8, episodes: int = 1, seed: int = EVAL_SEED, config=None) -> dict:
    """Deterministic episodes on held-out seeds: MAE and max pointing error in degrees, the signal kept
    (mean true gain of every dwell), mean reward, and how many of the episodes lost their target (ended
    more than a beamwidth off it: one such episode can be most of the MAE, so the median over the
    episodes of each one's MAE, median_mae_deg, is the figure the CLI shows beside `lost`)."""
    from trainer_svc.gym_env import TrackVecEnv

    env = TrackVecEnv(n_envs, config, seed=seed)
    errors, gains, rewards = [], [], []
    for _ in range(episodes):
        obs = env.reset()
        for _ in range(env.batch.cfg.episode_steps):
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, done, infos = env.step(action)
            errors.append([i["error_deg"] for i in infos])
            gains.append([i["gain"] for i in infos])
            rewards.append(reward)
    e = np.asarray(errors)
    ends = e[env.batch.cfg.episode_steps - 1::env.batch.cfg.episode_steps]   # (episodes, n_envs)
    per_episode = e.reshape(episodes, env.batch.cfg.episode_steps, -1).mean(axis=1)  # (episodes, n_envs)
    return {"mae_deg": float(e.mean()), "median_mae_deg": float(np.median(per_episode)),
            "max_deg": float(e.max()), "efficiency": float(np.mean(gains)),
            "mean_reward": float(np.mean(rewards)),
            "lost": int((ends > env.batch.cfg.sim.beamwidth_deg).sum()), "episodes": int(ends.size)}


def save_policy(model, directory: Path, card: dict) -> Path:
    """Policy weights only (no optimiser state), with its cards."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "policy.pt"
    model.policy.save(str(path))
    write_card(directory, card)
    return path


def write_card(directory: Path, card: dict) -> None:
    """card.json and a readable CARD.md."""
    (directory / "card.json").write_text(json.dumps(card, indent=2, default=str))
    lines = [f"# model card: {card['policy']}", ""] + [f"- **{k}**: {v}" for k, v in card.items() if k != "eval"]
    if card.get("eval"):
        lines += ["", "## evaluation (held-out seeds, deterministic)", ""]
        lines += [f"- {k}: {v}" for k, v in card["eval"].items()]
    (directory / "CARD.md").write_text("\n".join(lines) + "\n")


class TrainingCancelled(RuntimeError):
    """should_stop() said so: the run ended early, at the timesteps in the message."""


REWARD_STATS = "beamlock_vecnormalize.pkl"  # the reward normaliser's statistics, inside a checkpoint's ppo.zip


def _reward_normaliser(env, gamma: float, resume: Path | None, run_dir: Path):
    """(normaliser, how many returns its statistics had seen) for `normalize_reward`: for a run resumed
    from a checkpoint, the statistics it carries (REWARD_STATS, which SB3's loader passes over);
    otherwise, or for a checkpoint without them, fresh ones (count None).  Restarting them on a
    resume would rescale every reward the value function has learned, as a fresh run's first
    rollouts do."""
    from stable_baselines3.common.vec_env import VecNormalize

    if resume is not None:
        try:
            with zipfile.ZipFile(resume) as z:
                carried = z.read(REWARD_STATS) if REWARD_STATS in z.namelist() else None
        except (OSError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{resume}: not a checkpoint to resume from ({exc})") from None
        if carried is not None:
            stats = run_dir / "resumed-vecnormalize.pkl"
            stats.write_bytes(carried)
            venv = VecNormalize.load(str(stats), env)
            return venv, float(venv.ret_rms.count)
    return VecNormalize(env, norm_obs=False, norm_reward=True, gamma=gamma), None


def train(policy: str = "rl-paper", timesteps: int = 200_000, seed: int = 0, device: str = "cpu",
          eval_every: int = 20_000, out: Path | None = None, run_name: str | None = None, progress: bool = True,
          threads: int = 1, overrides: dict | None = None, on_eval=None, eval_envs: int = 8,
          on_checkpoint=None, should_stop=None, resume: Path | None = None, command: str | None = None,
          run_dir: Path | None = None) -> dict:
    """Train, evaluate every eval_every steps on held-out seeds, save the policy with its card.

    overrides: hyperparameters (and an "env" map) replacing those of hyperparams.yaml (tuning);
    on_eval(timesteps, result): called after each evaluation; it may raise to end the run (pruning);
    on_checkpoint(timesteps, path): after each evaluation, the whole PPO model (weights and optimiser
        state, `ppo.zip`) saved at that point, what `resume` takes;
    should_stop(): polled every step; True ends the run with TrainingCancelled (a cancelled job);
    resume: a `ppo.zip` checkpoint to go on from: its timesteps count towards `timesteps`, and the
        reward normaliser's statistics (`normalize_reward`) it carries go on too (REWARD_STATS);
    run_dir: the run's folder (config, TensorBoard, checkpoints); default runs/<run_name>.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from trainer_svc.gym_env import TrackVecEnv
    from agent_svc.policies.networks import count_parameters, paper_policy_kwargs

    torch.set_num_threads(threads)
    hp = load_hyperparams(policy)
    for key, value in (overrides or {}).items():
        hp[key] = {**hp.get("env", {}), **value} if key == "env" else value
    n_envs = hp.pop("n_envs")
    lr = hp.pop("learning_rate")
    network = hp.pop("network")
    normalize_reward = hp.pop("normalize_reward", False)
    env_overrides = hp.pop("env", {})
    from trainer_svc.env import EnvConfig

    known = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(env_overrides) - known)
    if unknown:  # refused before anything is written
        raise ValueError(f"unknown env setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    log_std_init = hp.pop("log_std_init", None)
    learning_rate = cosine_schedule(lr["initial"], lr["final"]) if isinstance(lr, dict) else float(lr)
    policy_kwargs = paper_policy_kwargs() if network == "paper-attention" else {"net_arch": [64, 64]}
    if log_std_init is not None:
        # The action noise PPO starts exploring with (SB3's default, 0, is a standard deviation of 1:
        # for `rl` on conscan, an action of zero is conscan itself, and one of 1 ten times its skip cost).
        policy_kwargs["log_std_init"] = float(log_std_init)
    run_name = run_name or f"{policy}-{dt.datetime.now().strftime('%Y%m%dT%H%M%S')}-s{seed}"
    run_dir = Path(run_dir) if run_dir else runs_dir() / run_name
    run_dir.mkdir(parents=True, exist_ok=True)
    out = Path(out) if out else run_dir / "model"
    if command is None:
        argv = ["beamlock", *sys.argv[1:]] if sys.argv and sys.argv[0].endswith(("cli.py", "beamlock")) else sys.argv
        command = " ".join(shlex.quote(a) for a in argv)

    env_cfg = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env_overrides.items()})
    env = TrackVecEnv(n_envs, env_cfg, seed=seed)
    resume = Path(resume) if resume is not None else None
    venv, restored_stats = (_reward_normaliser(env, hp.get("gamma", 0.99), resume, run_dir)
                            if normalize_reward else (env, None))
    config = {"policy": policy, "timesteps": timesteps, "seed": seed, "device": device, "n_envs": n_envs,
              "hyperparameters": {**hp, "learning_rate": lr, "network": network,
                                  "normalize_reward": normalize_reward,
                                  **({"log_std_init": log_std_init} if log_std_init is not None else {})},
              "env": dataclasses.asdict(env.batch.cfg), "command": command}
    (run_dir / "config.json").write_text(json.dumps(config, indent=2, default=str))
    if resume is not None:
        model = PPO.load(str(resume), env=venv, device=device, tensorboard_log=str(run_dir / "tb"))
        if model.num_timesteps >= timesteps:
            raise ValueError(f"the checkpoint is at {model.num_timesteps} steps, the run asks for {timesteps}")
    else:
        model = PPO("MlpPolicy", venv, learning_rate=learning_rate, policy_kwargs=policy_kwargs, seed=seed,
                    device=device, tensorboard_log=str(run_dir / "tb"), verbose=0, **hp)
    resumed_from = model.num_timesteps
    history: list[dict] = []

    class EvalInDegrees(BaseCallback):
        """Every eval_every steps: MAE in degrees on held-out seeds, to TensorBoard and the history."""

        def __init__(self):
            super().__init__()
            self.next_eval = (resumed_from // eval_every + 1) * eval_every

        def _on_step(self) -> bool:
            if should_stop is not None and should_stop():
                raise TrainingCancelled(f"cancelled at {self.num_timesteps} of {timesteps} steps")
            if self.num_timesteps >= self.next_eval:
                self.next_eval += eval_every
                result = evaluate(self.model.policy, n_envs=eval_envs, config=env_cfg) | {"timesteps": self.num_timesteps}
                history.append(result)
                for k in ("mae_deg", "max_deg", "mean_reward"):
                    self.logger.record(f"eval/{k}", result[k])
                ckpt = run_dir / "checkpoints" / f"{self.num_timesteps}"
                save_policy(self.model, ckpt, {"policy": policy, "env": config["env"], **result})
                if isinstance(venv, VecNormalize):
                    venv.save(str(ckpt / "vecnormalize.pkl"))  # the return statistics, to resume training
                if on_eval is not None:
                    on_eval(self.num_timesteps, result)
                if on_checkpoint is not None:
                    self.model.save(str(ckpt / "ppo.zip"))
                    if isinstance(venv, VecNormalize):
                        with zipfile.ZipFile(ckpt / "ppo.zip", "a") as z:  # one file to resume from, as sent
                            z.write(ckpt / "vecnormalize.pkl", REWARD_STATS)
                    on_checkpoint(self.num_timesteps, ckpt / "ppo.zip")
            return True

    wall0 = time.perf_counter()
    model.learn(total_timesteps=timesteps - resumed_from, callback=EvalInDegrees(), progress_bar=progress,
                reset_num_timesteps=resume is None)
    wall = time.perf_counter() - wall0
    final = evaluate(model.policy, n_envs=eval_envs, episodes=2, config=env_cfg)
    card = {"policy": policy, "command": command, "seed": seed, "timesteps": timesteps,
            "timesteps_done": int(model.num_timesteps),
            "wall_s": round(wall, 1), "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
            f"{torch.get_num_threads()} torch thread(s), device {device}",
            "parameters": count_parameters(model.policy), "hyperparameters": config["hyperparameters"],
            "env": config["env"], "eval": final, "history": history,
            **({"resumed_from": resumed_from} if resume is not None else {}),
            **({"resumed_reward_stats": restored_stats} if restored_stats is not None else {})}
    save_policy(model, out, card)
    (run_dir / "history.json").write_text(json.dumps(history, indent=2))
    return card
