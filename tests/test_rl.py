"""The training environment, the learned-policy adapter and its codec, and a smoke training."""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

import gymnasium as gym  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from agent_svc.policies import make_policy  # noqa: E402
from agent_svc.policies.base import Dwell, StepInput  # noqa: E402
from agent_svc.policies.rl import ModelError, RLPolicy  # noqa: E402
from conftest import Scripted, recorded_dwells, scenario_file  # noqa: E402
from sdr_svc.estimator import estimate_snr  # noqa: E402
from shared.physics import coords  # noqa: E402
from shared.codec import (ASSISTED, CODECS, PAPER, AimCodec, AssistedCodec, codec_from_env,  # noqa: E402
                          from_card)
from shared.physics.observation import SignalNormaliser  # noqa: E402
from shared.paths import MODELS  # noqa: E402

RL_FIT = MODELS / "rl-fit"  # the fit tracker's corrector, an `rl` model of the assisted mode
from shared.physics.snr import simulated_estimate  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from trainer_svc.env import SKY_LIMIT_DEG, EnvConfig, TrackBatch, eq4_reward, fold_into  # noqa: E402
from trainer_svc.gym_env import ENV_ID, TrackEnv, TrackVecEnv  # noqa: E402
from agent_svc.policies.networks import count_parameters, paper_policy_kwargs  # noqa: E402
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


def test_walks_head_home_and_drifts_turn_back_at_the_edge_of_the_sky():
    # A folded path is where a point bouncing between the limits is, and its direction there.
    x = np.array([0.0, 50.0, 80.0, 160.0, -90.0, 310.0])
    where, way = fold_into(x, 75.0)
    np.testing.assert_allclose(where, [0.0, 50.0, 70.0, -10.0, -60.0, 10.0])
    np.testing.assert_array_equal(way, [1, 1, -1, -1, -1, 1])
    # Fast walks and drifts over long episodes stay inside the mount's range: a drift turns back at
    # the edge, a walk (the simulator's physics) heads home beyond it within a degree or two, and
    # neither jumps.
    cfg = EnvConfig(kind_weights=(0.0, 0.5, 0.5, 0.0), sigma_v_range=(0.02, 0.025), drift_max_deg_s=0.05,
                    episode_steps=400)
    b = TrackBatch(32, cfg, seed=9)
    b.reset()
    walks, drifts = b.rows_of_kind[1], b.rows_of_kind[2]
    assert walks.size and drifts.size
    t, prev, beyond, came_back = b.t.copy(), b.target_xy(b.t.copy()), np.zeros(32, bool), np.zeros(32, bool)
    for _ in range(400):
        t = t + 14.0
        xy = b.target_xy(t)
        assert np.abs(xy[drifts]).max() <= SKY_LIMIT_DEG + 1e-9
        assert np.abs(xy[walks]).max() <= SKY_LIMIT_DEG + 3.0 <= 80.0
        assert np.abs(xy - prev).max() <= 0.05 * 14.0 + 1e-9   # no jump, only a turn
        out = (np.abs(xy) > SKY_LIMIT_DEG).any(axis=1)
        came_back |= beyond & ~out
        beyond |= out
        prev = xy
    assert came_back[walks].any()   # some walks got beyond the edge and headed home


def test_reward_is_eq4_inside_the_beam_and_zero_outside():
    r = eq4_reward(np.array([0.0, 1.0, 2.0, 3.0]), 2.0)
    assert r.tolist() == [100.0, 25.0, 0.0, 0.0]


def test_the_signal_reward_is_what_the_steps_dwells_collect_less_the_error():
    """reward = "signal": 100 x the mean true gain of the aim and the three scans the action chose,
    less error_penalty x the aim's error; a narrow scan keeps more of it than a wide one."""
    cfg = EnvConfig(mode="assisted", reward="signal", radius_range_deg=(0.1, 1.5))
    rewards = {}
    for factor in (-1.0, 1.0):  # the narrowest and the widest radius
        b = TrackBatch(16, cfg, seed=4)
        b.reset()
        for _ in range(5):
            _, reward, err, _ = b.step(np.tile([0.0, 0.0, factor], (16, 1)))
        assert np.allclose(reward, 100 * b.step_gain - cfg.error_penalty * err)
        assert np.all((b.step_gain > 0) & (b.step_gain <= 1))
        rewards[factor] = float(b.step_gain.mean())
    # Scans at 1.5 deg of a 2 deg beam keep exp(-4 ln2 (1.5/2)^2) = 0.21 each; at 0.1 deg, 0.99.
    assert rewards[-1.0] > 0.95 and rewards[1.0] < 0.45
    with pytest.raises(ValueError, match="reward = 'snr' is not one of 'eq4', 'linear', 'signal'"):
        TrackBatch(2, EnvConfig(reward="snr"))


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


@pytest.mark.parametrize("name, mode, model", [("rl-paper", "paper", None), ("rl", "assisted", RL_FIT)])
def test_the_live_policy_and_the_env_observe_and_decide_alike(name, mode, model):
    # The env's dwells fed to the live policy (the shipped model, its net answering the env's actions):
    # the same observation values, the same aims and scan radii, bit for bit.
    # (The env as the model was trained: its signal floor is its card's.)
    pol = make_policy(name, 1.0, model=model and str(model))
    batch = TrackBatch(1, EnvConfig(mode=mode, signal_floor=pol.codec.signal_floor), seed=5)
    log = recorded_dwells(batch)
    actions = np.random.default_rng(2).uniform(-1.0, 1.0, size=(12, 3))
    pol.net = Scripted(actions)
    obs = batch.reset()
    pol.reset(float(batch.aim[0, 0]), float(batch.aim[0, 1]), 0.0)
    for a in actions:
        aim_dwell, scans = log[-4], log[-3:]
        plan = pol.scan_plan(scans[0].t)
        assert (plan.x_deg, plan.y_deg, plan.radius_deg) == (*batch.aim[0], batch.radius_deg[0])
        t_aim = batch.t[0] + batch.move_s + batch.dwell_s / 2
        aim = pol.aim(StepInput(scans, aim_dwell, t_aim, None, batch.cfg.sim.beamwidth_deg))
        np.testing.assert_array_equal(pol.net.seen[-1], obs)
        obs = batch.step(a[None])[0]
        assert aim == tuple(batch.aim[0]) and pol.radius_factor == batch.radius_factor[0]
        np.testing.assert_array_equal(pol.prev_step_uv, batch.prev_step_uv[0])
    assert len(pol.net.seen) == len(actions) and len({float(o[0, 12]) for o in pol.net.seen}) > 1


def test_codecs_come_from_env_configs_and_refuse_wrong_values():
    assert EnvConfig().codec() == PAPER and EnvConfig(mode="assisted").codec() == ASSISTED
    tuned = codec_from_env({"mode": "assisted", "residual_deg": 0.02, "radius_range_deg": [0.4, 2.0], "tau_s": 9.0,
                            "signal_floor": "noise"})
    assert tuned == AssistedCodec(residual_deg=0.02, radius_range_deg=(0.4, 2.0))
    assert tuned.builder.max_radius_deg == 2.0 == tuned.largest_radius_deg
    # An env without a signal floor is a card from before it was a setting: the weakest level seen.
    assert codec_from_env({}) == legacy(PAPER) and codec_from_env({}, "assisted") == legacy(ASSISTED)
    for env, why in [({"mode": "rl"}, "unknown env mode 'rl'"), ({"max_step_deg": 0}, "max_step_deg must be positive"),
                     ({"min_radius_factor": 1.5}, r"min_radius_factor = 1.5 is out of range \[0.0, 1.0\]"),
                     ({"max_radius_deg": "1"}, "max_radius_deg must be a number, got str"),
                     ({"mode": "assisted", "radius_range_deg": [1.8, 0.5]}, "lo < hi"),
                     ({"signal_floor": "min"}, "signal_floor = 'min' is not one of 'noise', 'seen'")]:
        with pytest.raises(ValueError, match=why):
            codec_from_env(env)
    # The shipped cards: trained at the defaults, rl-fit before the signal floor was a setting.
    for name, mode, floor in (("rl-fit", "assisted", "seen"), ("rl-paper", "paper", "noise")):
        card = json.loads((MODELS / name / "card.json").read_text())
        assert from_card(card, mode) == dataclasses.replace(CODECS[mode](), signal_floor=floor)


def legacy(codec):
    return dataclasses.replace(codec, signal_floor=AimCodec.LEGACY["signal_floor"])


def test_the_signal_floor_is_the_noise_level_or_the_weakest_level_seen():
    levels = np.array([[800.0, 900.0, 1000.0]])
    noise, seen = SignalNormaliser(1, "noise"), SignalNormaliser(1, "seen")
    for norm in (noise, seen):
        norm.update(levels)
    np.testing.assert_allclose(noise(levels), [[0.8, 0.9, 1.0]])   # a fraction of the strongest
    np.testing.assert_allclose(seen(levels), [[0.0, 0.5, 1.0]])    # stretched over what was seen
    swapped = seen.with_floor("noise")                                # a model swapped in mid-session
    np.testing.assert_allclose(swapped(levels), noise(levels))
    assert seen.floor == "seen" and swapped.hi[0] == 1000.0
    with pytest.raises(ValueError, match="signal floor must be one of noise, seen"):
        SignalNormaliser(1, "zero")
    assert PAPER.normaliser(3).floor == "noise" and len(PAPER.normaliser(3).hi) == 3


def model_dir(path, name: str, card: dict | None):
    """A model directory at path: the shipped weights of `name` and the given card.json (None: no card)."""
    path.mkdir(parents=True)
    shutil.copy(MODELS / name / "policy.pt", path / "policy.pt")
    if card is not None:
        (path / "card.json").write_text(json.dumps(card))
    return path


def test_a_models_card_sets_its_codec_and_the_defaults_stand_in_without_one(tmp_path):
    card = {"policy": "rl", "env": {"mode": "assisted", "residual_deg": 0.02}}
    pol = make_policy("rl", 1.0, model=str(model_dir(tmp_path / "tuned", "rl-fit", card)))
    assert pol.codec.residual_deg == 0.02
    pol.net = Scripted([np.array([1.0, 1.0, 0.3])])
    pol.reset(10.0, 20.0, 0.0)
    scans = [Dwell(10.0 + 0.5 * np.cos(a), 20.0 + 0.5 * np.sin(a), 600.0, 27.8, 4.0 * k)
             for k, a in enumerate(np.radians([90.0, 210.0, 330.0]))]
    x, y = pol.aim(StepInput(scans, Dwell(10.0, 20.0, 900.0, 29.5, -3.0), 20.0, None, 2.0))
    u, v = coords.local_offsets(*pol.pred[0], x, y)  # the full correction, on both axes
    assert u == pytest.approx(0.02, abs=1e-12) and v == pytest.approx(0.02, abs=1e-12)
    for i, card in enumerate([None, {"policy": "rl"}]):
        assert make_policy("rl", 1.0, model=str(model_dir(tmp_path / f"plain{i}", "rl-fit", card))).codec == legacy(ASSISTED)


def test_a_card_of_another_mode_or_with_wrong_values_is_a_clear_error(tmp_path):
    cases = [("rl", "rl-fit", {"env": {"mode": "paper"}}, "trained in the env's 'paper' mode; 'rl' runs assisted, scheduled"),
             ("rl-paper", "rl-paper", {"env": {"mode": "assisted"}}, "trained in the env's 'assisted' mode; 'rl-paper' runs paper"),
             ("rl", "rl-fit", {"env": {"residual_deg": -0.1}}, "residual_deg must be positive")]
    for i, (name, weights, card, why) in enumerate(cases):
        with pytest.raises(ModelError, match=why):
            make_policy(name, 1.0, model=str(model_dir(tmp_path / str(i), weights, card)))
    junk = model_dir(tmp_path / "junk", "rl-fit", None)
    (junk / "card.json").write_text("{not json")
    with pytest.raises(ModelError, match="card.json"):
        make_policy("rl", 1.0, model=str(junk))


def test_a_swap_takes_the_new_models_codec_and_a_refused_one_changes_nothing(tmp_path):
    pol = make_policy("rl", 1.0, model=str(RL_FIT))
    wide = {"env": {"mode": "assisted", "residual_deg": 0.02, "radius_range_deg": [0.4, 2.0]}}
    pol.swap_model(model_dir(tmp_path / "wide", "rl-fit", wide))
    assert pol.codec.residual_deg == 0.02 and pol.max_scan_radius_deg == 2.0
    net, codec = pol.net, pol.codec
    with pytest.raises(ModelError, match="env mode 'paper'"):
        pol.swap_model(model_dir(tmp_path / "mislabelled", "rl-fit", {"env": {"mode": "paper"}}))
    with pytest.raises(ModelError, match="expects observations of shape"):
        pol.swap_model(MODELS / "rl-paper")  # the paper's 13 values: its weights say so before its card
    assert pol.net is net and pol.codec is codec


def test_paper_network_has_about_400k_parameters():
    model = PPO("MlpPolicy", TrackVecEnv(2, seed=0), policy_kwargs=paper_policy_kwargs(), device="cpu")
    assert 395_000 <= count_parameters(model.policy) <= 420_000


def test_cosine_schedule_runs_from_the_initial_to_the_final_rate():
    lr = cosine_schedule(5.5e-5, 2.97e-8)
    assert lr(1.0) == pytest.approx(5.5e-5) and lr(0.0) == pytest.approx(2.97e-8)
    assert lr(0.75) > lr(0.5) > lr(0.25)


@pytest.mark.slow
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
    from beamlock.inprocess import LocalTelescope
    from sim_svc.world import World

    result = TrackingSession(sc, pol, LocalTelescope(World(sc, speed=0.0), sc)).run()
    assert result.phase == "DONE" and len(result.steps) > 5
    assert all(s.error_deg is not None for s in result.steps)


ASSISTED_ENV = EnvConfig(mode="assisted", kind_weights=(0.5, 0.5, 0.0, 0.0), sigma_v_range=(0.002, 0.01),
                     start_offset_deg=0.2, episode_steps=48)


def test_assisted_env_with_no_correction_tracks_like_fit():
    b = TrackBatch(6, ASSISTED_ENV, seed=4)
    obs = b.reset()
    assert b.codec == ASSISTED and obs.shape == (6, 17)
    errors = [b.step(np.zeros((6, 3)))[2] for _ in range(ASSISTED_ENV.episode_steps)]
    assert np.mean(errors[10:]) < 0.03  # the fit tracker alone, at a 1.15 deg scan radius


def test_rl_policy_is_built_on_the_envs_assisted_codec_and_runs_a_session(tmp_path):
    from agent_svc.policies.rl import AssistedRLPolicy
    from agent_svc.session import TrackingSession
    from beamlock.inprocess import LocalTelescope
    from sim_svc.world import World

    env = TrackVecEnv(2, ASSISTED_ENV, seed=0)
    save_policy(PPO("MlpPolicy", env, n_steps=16, batch_size=32, device="cpu"), tmp_path / "rl",
                {"policy": "rl", "env": dataclasses.asdict(ASSISTED_ENV)})
    pol = make_policy("rl", 1.0, model=str(tmp_path / "rl"))
    assert isinstance(pol, AssistedRLPolicy) and pol.codec == env.batch.codec
    with pytest.raises(ModelError, match="expects observations of shape"):
        RLPolicy(tmp_path / "rl")  # a 17-value model offered to the paper's 13-value policy
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})
    sc = load_scenario(path)
    result = TrackingSession(sc, pol, LocalTelescope(World(sc, speed=0.0), sc)).run()
    errors = [s.error_deg for s in result.steps]
    assert result.phase == "DONE" and len(errors) > 40
    assert np.mean(errors[10:]) < 0.05  # an untrained correction is tiny: the fit inside carries it


def test_training_writes_its_env_into_the_card_and_the_agent_runs_at_that_scale(tmp_path, monkeypatch):
    import trainer_svc.train as training

    monkeypatch.setenv("BEAMLOCK_RUNS", str(tmp_path / "runs"))
    small = {"n_envs": 2, "n_steps": 16, "batch_size": 32, "n_epochs": 1,
             "env": {"residual_deg": 0.02, "episode_steps": 8}}
    training.train("rl-fit", timesteps=32, eval_every=32, out=tmp_path / "m", run_name="smoke", progress=False,
                   overrides=small, eval_envs=2)
    card = json.loads((tmp_path / "m" / "card.json").read_text())
    env = card["env"]
    assert (env["mode"], env["reward"], env["residual_deg"], env["episode_steps"]) == ("assisted", "signal", 0.02, 8)
    assert env["radius_range_deg"] == [0.3, 1.5] and env["error_penalty"] == 3000.0
    assert env["sim"]["beamwidth_deg"] == 2.0
    assert "- **env**: {" in (tmp_path / "m" / "CARD.md").read_text()
    assert json.loads((tmp_path / "runs" / "smoke" / "checkpoints" / "32" / "card.json").read_text())["env"] == env
    assert make_policy("rl", 1.0, model=str(tmp_path / "m")).codec == AssistedCodec(residual_deg=0.02,
                                                                                    radius_range_deg=(0.3, 1.5))
    assert card["eval"]["efficiency"] > 0.0
    assert card["eval"]["episodes"] == 4 and 0 <= card["eval"]["lost"] <= 4   # two episodes of two envs


def test_a_resumed_run_goes_on_with_the_reward_normalisers_statistics(tmp_path, monkeypatch):
    """A checkpoint's ppo.zip carries the return statistics (normalize_reward), and a run resumed from
    it starts from them, not afresh; a checkpoint without them still resumes, with fresh ones."""
    import zipfile

    import trainer_svc.train as training

    monkeypatch.setenv("BEAMLOCK_RUNS", str(tmp_path / "runs"))
    small = {"n_envs": 2, "n_steps": 16, "batch_size": 32, "n_epochs": 1, "env": {"episode_steps": 8}}
    saved = []
    training.train("rl-fit", timesteps=64, eval_every=32, out=tmp_path / "m", run_name="first", progress=False,
                   overrides=small, eval_envs=2, on_checkpoint=lambda steps, path: saved.append((steps, path)))
    steps, ckpt = saved[-1]
    assert steps == 64 and training.REWARD_STATS in zipfile.ZipFile(ckpt).namelist()
    import pickle

    count = pickle.loads((ckpt.parent / "vecnormalize.pkl").read_bytes()).ret_rms.count
    assert count > 64  # one return per env and step, and the initial epsilon
    card = training.train("rl-fit", timesteps=96, eval_every=32, out=tmp_path / "m2", run_name="again",
                          progress=False, overrides=small, eval_envs=2, resume=ckpt)
    assert card["resumed_from"] == 64 and card["resumed_reward_stats"] == pytest.approx(count)
    bare = tmp_path / "bare.zip"
    with zipfile.ZipFile(ckpt) as src, zipfile.ZipFile(bare, "w") as dst:
        for name in src.namelist():
            if name != training.REWARD_STATS:
                dst.writestr(name, src.read(name))
    card = training.train("rl-fit", timesteps=96, eval_every=32, out=tmp_path / "m3", run_name="bare",
                          progress=False, overrides=small, eval_envs=2, resume=bare)
    assert card["resumed_from"] == 64 and "resumed_reward_stats" not in card


def test_a_model_scales_to_the_beam_it_observes():
    """A model trained on the 2 deg beam, on a beam k times as wide, scans and steps k times as far and
    sees the same observation: the Gaussian beam is the same in units of its width."""
    from agent_svc.policies import make_policy
    from shared.codec import AssistedCodec, PaperCodec

    assert AssistedCodec().scaled(0.09) == AssistedCodec(residual_deg=0.05 * 0.09, radius_range_deg=(0.027, 0.135),
                                                         observation_step_deg=0.09)
    assert PaperCodec(max_radius_deg=1.0, max_step_deg=1.0).scaled(2.0) == PaperCodec(max_radius_deg=2.0,
                                                                                      max_step_deg=2.0)
    wide, narrow = make_policy("rl", 1.0, model=str(RL_FIT)), make_policy("rl", 1.0, model=str(RL_FIT), beamwidth_deg=0.18)
    assert wide.codec == make_policy("rl", 1.0, model=str(RL_FIT), beamwidth_deg=2.0).codec  # the beam it was trained on
    assert narrow.codec.radius_range_deg == pytest.approx(tuple(r * 0.09 for r in wide.codec.radius_range_deg))
    # The same scan, k times smaller, gives the same observation.
    k = 0.09
    rng = np.random.default_rng(0)
    centre = np.array([[20.0, -15.0]])
    offsets = rng.uniform(-1.0, 1.0, (1, 3, 2))
    levels = rng.uniform(10.0, 1000.0, (1, 3))
    obs = []
    for codec, scale in ((wide.codec, 1.0), (narrow.codec, k)):
        from shared.physics import coords
        from shared.physics.observation import SignalNormaliser

        xy = np.stack(coords.from_local_offsets(centre[:, None, 0], centre[:, None, 1], offsets[..., 0] * scale,
                                                offsets[..., 1] * scale), -1)
        pred = np.stack(coords.from_local_offsets(centre[:, 0], centre[:, 1], np.array([0.02 * scale]),
                                                  np.array([-0.01 * scale])), -1)
        obs.append(codec.encode(centre, xy, levels, np.array([500.0]), SignalNormaliser(1), np.array([[0.1, 0.0]]) * scale,
                                np.array([0.5]), pred=pred, velocity=np.array([[1e-3, 2e-3]]) * scale))
    np.testing.assert_allclose(obs[0], obs[1], atol=1e-5)
    with pytest.raises(ValueError, match="beam scale must be positive"):
        AssistedCodec().scaled(0.0)
