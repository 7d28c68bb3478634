"""The training environment, the learned-policy adapter, and a smoke training."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

import gymnasium as gym  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from agent_svc.policies import make_policy  # noqa: E402
from agent_svc.policies.rl import ModelError, RLPolicy  # noqa: E402
from conftest import scenario_file  # noqa: E402
from sdr_svc.estimator import estimate_snr, simulated_estimate  # noqa: E402
from shared.observation import PAPER_OBSERVATION  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from trainer_svc.env import EnvConfig, TrackBatch, eq4_reward  # noqa: E402
from trainer_svc.gym_env import ENV_ID, TrackEnv, TrackVecEnv  # noqa: E402
from trainer_svc.networks import count_parameters, paper_policy_kwargs  # noqa: E402
from trainer_svc.train import cosine_schedule, evaluate, save_policy  # noqa: E402


def test_env_passes_both_checkers_without_a_warning():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(ENV_ID).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check(env, warn=True)
        gym_check(env)
    assert [str(w.message) for w in caught] == []


def test_episodes_are_truncated_not_terminated():
    env = TrackEnv(EnvConfig(episode_steps=5))
    env.reset(seed=3)
    flags = [env.step(np.zeros(3, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags[:4] == [(False, False)] * 4 and flags[4] == (False, True)


def test_same_seed_same_episode_and_targets_move():
    a, b = TrackBatch(4, seed=7), TrackBatch(4, seed=7)
    oa, ob = a.reset(), b.reset()
    assert np.array_equal(oa, ob)
    start = a.target_xy(a.t.copy())
    b.target_xy(b.t.copy())  # the same draws on both (a random walk advances)
    for _ in range(20):
        act = np.zeros((4, 3))
        ra, rb = a.step(act), b.step(act)
        assert np.array_equal(ra[0], rb[0]) and np.array_equal(ra[1], rb[1])
    moved = np.hypot(*(a.target_xy(a.t.copy()) - start).T)
    assert (moved[a.kind != 3] > 0.01).all()


def test_reward_is_eq4_inside_the_beam_and_zero_outside():
    r = eq4_reward(np.array([0.0, 1.0, 2.0, 3.0]), 2.0)
    assert r.tolist() == [100.0, 25.0, 0.0, 0.0]


def test_on_axis_dwells_match_the_simulators_statistics():
    # The env's dwell SNR (no IQ) against sdr_svc's estimator on the simulator's IQ model.
    b = TrackBatch(20000, EnvConfig(kind_weights=(0, 0, 0, 1)), seed=1)
    b.reset()
    tgt = b.target_xy(b.t.copy())
    b.noise.cfg = b.noise.cfg  # same paper-additive profile as the World
    _, snr, err = b._dwell(tgt, b.t.copy())
    rel = snr / 1000.0 / np.exp(-4 * np.log(2) * (err / 2.0) ** 2)
    assert rel.mean() == pytest.approx(0.975, abs=0.002)     # U(0.95, 1) on the 30 dB peak
    assert rel.std() == pytest.approx(0.05 / np.sqrt(12), rel=0.15)
    rng = np.random.default_rng(2)
    n, k = 2048, 256
    truth = 500.0
    real = []
    for _ in range(300):
        iq = np.sqrt(truth) * np.exp(1j * (2 * np.pi * k * np.arange(n) / n + rng.uniform(0, 6.28)))
        iq = iq + (rng.standard_normal(n) + 1j * rng.standard_normal(n)) * np.sqrt(0.5)
        real.append(estimate_snr(iq, k, noise_floor=1.0).snr_linear)
    sim = simulated_estimate(np.full(300, truth), n, rng)
    assert np.std(sim) == pytest.approx(np.std(real), rel=0.3)
    assert np.mean(sim) == pytest.approx(np.mean(real), rel=0.01)


def test_the_observation_builder_is_one_object_in_env_and_agent(tmp_path):
    env = TrackVecEnv(2, seed=0)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=32, device="cpu")
    save_policy(model, tmp_path / "m", {"policy": "rl-paper"})
    agent_policy = RLPolicy(tmp_path / "m")
    assert env.batch.builder is PAPER_OBSERVATION and agent_policy.builder is PAPER_OBSERVATION


def test_paper_network_has_about_400k_parameters():
    model = PPO("MlpPolicy", TrackVecEnv(2, seed=0), policy_kwargs=paper_policy_kwargs(), device="cpu")
    assert 395_000 <= count_parameters(model.policy) <= 420_000


def test_cosine_schedule_runs_from_the_initial_to_the_final_rate():
    lr = cosine_schedule(5.5e-5, 2.97e-8)
    assert lr(1.0) == pytest.approx(5.5e-5) and lr(0.0) == pytest.approx(2.97e-8)
    assert lr(0.75) > lr(0.5) > lr(0.25)


def test_a_smoke_training_learns_to_close_on_the_source():
    cfg = EnvConfig(episode_steps=32, kind_weights=(0, 0, 0, 1), start_offset_deg=0.6)
    model = PPO("MlpPolicy", TrackVecEnv(16, cfg, seed=1), n_steps=64, batch_size=256, learning_rate=1e-3,
                gamma=0.9, seed=1, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    before = evaluate(model.policy, 16, seed=99, config=cfg)
    model.learn(6000)
    after = evaluate(model.policy, 16, seed=99, config=cfg)
    assert after["mean_reward"] > before["mean_reward"] + 10
    assert after["mae_deg"] < 0.5 * before["mae_deg"]


def test_bad_model_files_are_clear_errors_and_the_current_model_stays(tmp_path):
    with pytest.raises(ModelError, match="no model file"):
        RLPolicy(tmp_path / "nothing-here")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "policy.pt").write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a beamlock policy file"):
        RLPolicy(junk)
    env = TrackVecEnv(2, seed=0)
    save_policy(PPO("MlpPolicy", env, n_steps=16, batch_size=32, device="cpu"), tmp_path / "good", {"policy": "x"})
    pol = RLPolicy(tmp_path / "good")
    net = pol.net
    with pytest.raises(ModelError):
        pol.swap_model(junk)
    assert pol.net is net


def test_a_learned_policy_runs_a_session_through_the_same_loop(tmp_path):
    env = TrackVecEnv(2, seed=0)
    save_policy(PPO("MlpPolicy", env, n_steps=16, batch_size=32, device="cpu"), tmp_path / "m", {"policy": "x"})
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})
    sc = load_scenario(path)
    import agent_svc.policies.rl as rl

    pol = make_policy("rl-paper", 1.0, model=str(tmp_path / "m"))
    assert isinstance(pol, rl.RLPolicy)
    from agent_svc.session import TrackingSession
    from sim_svc.local import LocalTelescope
    from sim_svc.world import World

    result = TrackingSession(sc, pol, LocalTelescope(World(sc, speed=0.0), sc)).run()
    assert result.phase == "DONE" and len(result.steps) > 5
    assert all(s.error_deg is not None for s in result.steps)


ASSISTED = EnvConfig(mode="assisted", kind_weights=(0.5, 0.5, 0.0, 0.0), sigma_v_range=(0.002, 0.01),
                     start_offset_deg=0.2, episode_steps=48)


def test_assisted_env_with_no_correction_tracks_like_fit():
    from shared.observation import ASSISTED_OBSERVATION

    b = TrackBatch(6, ASSISTED, seed=4)
    assert b.builder is ASSISTED_OBSERVATION
    obs = b.reset()
    assert obs.shape == (6, ASSISTED_OBSERVATION.size)
    errors = [b.step(np.zeros((6, 3)))[2] for _ in range(ASSISTED.episode_steps)]
    assert np.mean(errors[10:]) < 0.03  # the fit tracker alone, at a 1.15 deg scan radius


def test_rl_policy_is_built_on_the_same_assisted_builder_and_runs_a_session(tmp_path):
    from agent_svc.policies.rl import AssistedRLPolicy
    from agent_svc.session import TrackingSession
    from shared.observation import ASSISTED_OBSERVATION
    from sim_svc.local import LocalTelescope
    from sim_svc.world import World

    env = TrackVecEnv(2, ASSISTED, seed=0)
    save_policy(PPO("MlpPolicy", env, n_steps=16, batch_size=32, device="cpu"), tmp_path / "rl", {"policy": "rl"})
    pol = make_policy("rl", 1.0, model=str(tmp_path / "rl"))
    assert isinstance(pol, AssistedRLPolicy) and pol.builder is ASSISTED_OBSERVATION is env.batch.builder
    with pytest.raises(ModelError, match="expects observations of shape"):
        RLPolicy(tmp_path / "rl")  # a 17-value model offered to the paper's 13-value policy
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})
    sc = load_scenario(path)
    result = TrackingSession(sc, pol, LocalTelescope(World(sc, speed=0.0), sc)).run()
    errors = [s.error_deg for s in result.steps]
    assert result.phase == "DONE" and len(errors) > 40
    assert np.mean(errors[10:]) < 0.05  # an untrained correction is tiny: the fit inside carries it
