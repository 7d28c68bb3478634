"""The environment as gymnasium and Stable-Baselines3 see it: one dish (gymnasium.Env,
registered as beamlock/Track-v0) or a batch of them (an SB3 VecEnv) over the same batch: a
TrackBatch, or in the scheduled mode a ScheduleBatch (trainer_svc/schedule_env.py): BATCHES."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from shared.codec import CODECS
from trainer_svc.env import EnvConfig, TrackBatch
from trainer_svc.schedule_env import ScheduleBatch

ENV_ID = "beamlock/Track-v0"
BATCHES = {"paper": TrackBatch, "assisted": TrackBatch, "scheduled": ScheduleBatch}  # what steps each mode
assert set(BATCHES) == set(CODECS), "an env mode without a batch, or a batch without a codec"


def make_batch(n: int, config: EnvConfig, seed: int | None = None) -> TrackBatch:
    """The batch that steps this config's protocol."""
    return BATCHES[config.mode](n, config, seed=seed)


def action_space(batch: TrackBatch) -> spaces.Box:
    """Symmetric, as SB3 wants: the codec's action_size values (the paper's radius factor a2 in [0, 1]
    is (a + 1) / 2 of the third)."""
    return spaces.Box(low=-1.0, high=1.0, shape=(batch.codec.action_size,), dtype=np.float32)


def observation_space(batch: TrackBatch) -> spaces.Box:
    return spaces.Box(low=batch.codec.builder.low, high=batch.codec.builder.high, dtype=np.float32)


class TrackEnv(gym.Env):
    """One dish: the paper's scan/track step; info carries the true pointing error."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None):
        self.config = config or EnvConfig()
        self.batch = make_batch(1, self.config)
        self.observation_space = observation_space(self.batch)
        self.action_space = action_space(self.batch)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.batch = make_batch(1, self.config, seed=seed)
        obs = self.batch.reset()
        return obs[0], {"error_deg": float(self.batch.last_error[0])}

    def step(self, action):
        obs, reward, err, truncated = self.batch.step(np.asarray(action, dtype=float).reshape(1, -1))
        return obs[0], float(reward[0]), False, bool(truncated[0]), {"error_deg": float(err[0])}


class TrackVecEnv(VecEnv):
    """n dishes stepping together in numpy; all episodes end together and reset together."""

    def __init__(self, n: int, config: EnvConfig | None = None, seed: int | None = None):
        self.batch = make_batch(n, config or EnvConfig(), seed=seed)
        self.render_mode = None
        space = action_space(self.batch)
        super().__init__(n, observation_space(self.batch), space)
        self._actions = np.zeros((n, space.shape[0]))
        self._episode_return = np.zeros(n)
        self._episode_error = np.zeros(n)

    def reset(self):
        self._episode_return[:] = 0.0
        self._episode_error[:] = 0.0
        return self.batch.reset()

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions, dtype=float)

    def step_wait(self):
        obs, reward, err, truncated = self.batch.step(self._actions)
        self._episode_return += reward
        self._episode_error += err
        infos: list[dict[str, Any]] = [{"error_deg": float(e), "gain": float(g)}
                                       for e, g in zip(err, self.batch.step_gain)]
        if truncated.all():
            steps = self.batch.steps[0]
            for i, info in enumerate(infos):
                info["terminal_observation"] = obs[i]
                info["TimeLimit.truncated"] = True
                info["episode"] = {"r": float(self._episode_return[i]), "l": int(steps),
                                   "mae_deg": float(self._episode_error[i] / steps)}
            obs = self.reset()
        return obs, reward.astype(np.float32), truncated.copy(), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices

    def seed(self, seed: int | None = None):
        self.batch = make_batch(self.num_envs, self.batch.cfg, seed=seed)
        return [seed] * self.num_envs


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="trainer_svc.gym_env:TrackEnv")


register()
