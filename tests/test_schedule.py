"""`rl` as the scheduler of the conscan tracker (env mode "scheduled"): shared/codec.py ScheduleCodec,
trainer_svc/schedule_env.py, agent_svc/policies/rl.py's ScheduledRLPolicy."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import Scripted, recorded_dwells, scenario_file
from agent_svc.policies import PolicySetup, make_policy
from agent_svc.policies.conscan import ConscanBatch, ConscanSettings
from agent_svc.policies.rl import ModelError, ScheduledRLPolicy
from shared.codec import FEATURE_NAMES, SCHEDULED, ScheduleCodec
from agent_svc.session import TrackingSession
from beamlock.inprocess import LocalTelescope
from shared.paths import MODELS
from shared.scenario import load_scenario
from sim_svc.world import World
from trainer_svc.env import EnvConfig
from trainer_svc.schedule_env import ScheduleBatch

# An hour and ten minutes of M33 with a 0.5 deg pointing-model error: conscan skips in its second half.
SHORT = {"start": "2025-08-22T00:00:00+07:00", "end": "2025-08-22T01:10:00+07:00"}
CFG = EnvConfig(mode="scheduled", reward="signal", error_penalty=1000.0, error_cap_deg=0.5, episode_steps=40,
                peak_snr_db_range=(6.0, 35.0), kind_weights=(0.4, 0.3, 0.15, 0.15))


def _zero_action_model(directory, cfg=CFG, bias=(0.0, 0.0)):
    """A scheduled model whose action is `bias` whatever it sees (its action layer zeroed)."""
    import torch
    from stable_baselines3 import PPO

    from trainer_svc.gym_env import TrackVecEnv
    from trainer_svc.train import save_policy

    model = PPO("MlpPolicy", TrackVecEnv(2, cfg, seed=0), n_steps=16, batch_size=32, device="cpu")
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(torch.tensor(bias))
    save_policy(model, directory, {"policy": "rl", "env": dataclasses.asdict(cfg)})
    return directory


@pytest.fixture(scope="module")
def short_m33(tmp_path_factory):
    return load_scenario(scenario_file(tmp_path_factory.mktemp("sched"), base="pointing-error.toml", scenario=SHORT))


def _session(scenario, policy):
    return TrackingSession(scenario, policy, LocalTelescope(World(scenario, speed=0.0), scenario)).run()


def _record(result):
    return [(s.scan_x_deg, s.scan_y_deg, s.scan_radius_deg, s.aim_cmd_x_deg, s.aim_cmd_y_deg, s.aim_dwells,
             s.error_deg) for s in result.steps]


def _attr(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _numbers(record):
    return np.array([v for r in record for part in (*r[:5], r[6]) for v in np.ravel(part)], dtype=float)


def test_an_action_of_zero_is_conscan_itself_on_the_dish(short_m33, tmp_path):
    """Through the live path (features, the network, decode, the scaled plan), a model that always
    says 0 tracks exactly as conscan does: same scans, same skips, same aims."""
    model = _zero_action_model(tmp_path / "zero")
    radius = short_m33.agent.scan_radius_deg
    rl = make_policy("rl", radius, model=str(model))
    assert isinstance(rl, ScheduledRLPolicy)
    ours, theirs = _session(short_m33, rl), _session(short_m33, make_policy("conscan", radius))
    assert ours.phase == theirs.phase == "DONE"
    assert len(ours.steps) > 50
    assert sum(1 for s in theirs.steps if not s.scan_x_deg) > 0  # conscan skipped: the skip path is covered
    ours, theirs = _record(ours), _record(theirs)
    assert [r[5] for r in ours] == [r[5] for r in theirs]  # the same allocation, step by step
    # Both run the one conscan tracker: a zero action is conscan's own choice, to the bit.
    assert np.array_equal(_numbers(ours), _numbers(theirs))


def test_the_action_moves_the_plan_as_it_says(short_m33, tmp_path):
    """Skipping made ten times cheaper skips more than conscan; ten times dearer, less; a radius
    scale of 2 scans wider."""
    radius = short_m33.agent.scan_radius_deg

    def run(bias):
        pol = make_policy("rl", radius, model=str(_zero_action_model(tmp_path / f"b{bias}", bias=bias)))
        steps = _session(short_m33, pol).steps[20:]
        scanned = [s for s in steps if s.scan_x_deg]
        return sum(1 for s in steps if not s.scan_x_deg), np.mean([s.scan_radius_deg for s in scanned])

    skips0, radius0 = run((0.0, 0.0))
    more, _ = run((0.0, 1.0))
    fewer, _ = run((0.0, -1.0))
    _, wider = run((1.0, -1.0))
    assert fewer < skips0 < more
    assert wider > 1.5 * radius0


def test_a_step_is_four_moves_and_four_dwells_whatever_it_scans():
    b = ScheduleBatch(16, CFG, seed=3)
    b.reset()
    step_s = 4 * (b.move_s + b.dwell_s)
    for action in ([0.0, 1.0], [0.0, -1.0], [0.5, 1.0]):
        for _ in range(5):
            t0 = b.t.copy()
            obs, reward, err, _ = b.step(np.tile(action, (16, 1)))
            assert np.allclose(b.t - t0, step_s)
            assert obs.shape == (16, len(FEATURE_NAMES)) and obs.dtype == np.float32 and np.isfinite(obs).all()
            # The reward is the step's signal less the capped error's penalty.
            expect = 100.0 * b.step_gain - CFG.error_penalty * np.minimum(err, CFG.error_cap_deg)
            assert np.allclose(reward, expect)
    assert (b.n_scans == 0).any() and (b.n_scans == 3).any()


def test_the_env_tracks_with_conscan_at_zero_action():
    """The environment's sources are tracked: with an ephemeris to 0.02 deg, without one to 0.06."""
    cfg = dataclasses.replace(CFG, episode_steps=120, peak_snr_db_range=None)
    b = ScheduleBatch(48, cfg, seed=5)
    b.reset()
    errors = np.array([b.step(np.zeros((48, 2)))[2] for _ in range(cfg.episode_steps)])[20:]
    with_eph = np.isin(b.kind, (0, 3))
    assert errors[:, with_eph].mean() < 0.02
    assert errors[:, b.kind == 1].mean() < 0.06


def test_the_env_refuses_a_bad_config():
    for change, why in [({"reward": "eq4"}, "unknown reward 'eq4' for the 'scheduled' mode; known: signal"),
                        ({"eph_offset_deg": -1.0}, "eph_offset_deg"),
                        ({"error_cap_deg": 0.0}, "error_cap_deg must be positive"),
                        ({"peak_snr_db_range": (30.0, 6.0)}, "lo <= hi"),
                        ({"radius_scale_max": 0.9}, r"radius_scale_max = 0.9 is out of range \(1.0, ")]:
        with pytest.raises(ValueError, match=why):
            ScheduleBatch(2, dataclasses.replace(CFG, **change))
    # The fields every mode shares are checked for every mode.
    from trainer_svc.env import TrackBatch

    for change, why in [({"peak_snr_db_range": (30.0, 6.0)}, "lo <= hi"), ({"error_cap_deg": -1.0}, "error_cap_deg")]:
        with pytest.raises(ValueError, match=why):
            TrackBatch(2, EnvConfig(mode="assisted", reward="signal", **change))


def test_the_codec_refuses_bad_scales_and_bad_actions_change_nothing():
    with pytest.raises(ValueError, match=r"radius_scale_max = 1.0 is out of range \(1.0, "):
        ScheduleCodec(radius_scale_max=1.0)
    with pytest.raises(ValueError, match="skip_scale_max must be a finite number, got nan"):
        ScheduleCodec(skip_scale_max=float("nan"))
    radius_scale, skip_scale = SCHEDULED.decode(np.array([[np.nan, 7.0], [-3.0, np.inf]]))
    assert np.allclose(radius_scale, [1.0, 0.5]) and np.allclose(skip_scale, [0.1, 0.1])


def test_the_plan_scales_stay_in_the_grid_and_default_to_conscan():
    batch = ConscanBatch(3, ConscanSettings(scan_radius_deg=1.0))
    batch.reset(np.zeros((3, 2)), np.zeros(3))
    t = np.full(3, 7.0)
    _, _, plain, n_plain = batch.scan_plan(t)
    batch.reset(np.zeros((3, 2)), np.zeros(3))
    _, _, scaled, _ = batch.scan_plan(t, radius_scale=np.array([1.0, 100.0, 1e-6]))
    assert (n_plain == 3).all()
    assert scaled[0] == plain[0]
    assert scaled[1] == pytest.approx(batch.settings.radii[-1]) and scaled[2] == pytest.approx(batch.settings.radii[0])


def test_a_model_of_another_mode_is_refused_and_the_old_one_kept(tmp_path):
    pol = make_policy("rl", 1.0, model=str(_zero_action_model(tmp_path / "zero")))
    net = pol.net
    with pytest.raises(ModelError, match="expects observations of shape"):
        pol.swap_model(MODELS / "rl-fit")
    bad = _zero_action_model(tmp_path / "bad")
    card = json.loads((bad / "card.json").read_text())
    card["env"]["radius_scale_max"] = 0.5
    (bad / "card.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="radius_scale_max"):
        pol.swap_model(bad)
    assert pol.net is net


@pytest.mark.parametrize("servo_fraction", [0.0, 1.0], ids=["paper-timing", "servo-timing"])
def test_the_live_rl_and_the_env_see_plan_and_track_alike(tmp_path, servo_fraction):
    """The env's dwells fed to the live policy, its network answering the env's actions: the same
    observations bit for bit, the same plans, and the same tracker state after every step, in
    either timing (in servo timing the scan-to-aim lead is the dish's own, as the session's is)."""
    from agent_svc.policies.base import StepInput

    batch = ScheduleBatch(1, dataclasses.replace(CFG, episode_steps=200, servo_fraction=servo_fraction), seed=11)
    log = recorded_dwells(batch)
    actions = np.random.default_rng(4).uniform(-1.0, 1.0, size=(120, 2))
    actions[::3, 1] = 1.0  # skipping often, so both kinds of step are replayed
    pol = ScheduledRLPolicy(_zero_action_model(tmp_path / "zero"),
                            setup=PolicySetup(CFG.max_radius_deg, samples_per_dwell=CFG.receiver.samples_per_dwell))
    pol.net = Scripted(actions)
    obs = batch.reset()
    tr = batch.tracker
    pol.reset(float(tr.eph_xy[0, 0]), float(tr.eph_xy[0, 1]), 0.0, tuple(tr.eph_v[0]))
    prev_aims, kinds = [log[-1]], set()
    for a in actions:
        log.clear()
        # The session's aim time: the scans' end plus the lead measured the step before (its aim_lead_s).
        t_start, lead = float(batch.t[0]), float(np.ravel(batch.lead_s)[0])
        plan = pol.scan_plan(t_start + lead / 2)
        np.testing.assert_array_equal(pol.net.seen[-1], obs)
        obs = batch.step(a[None])[0]
        n = int(batch.n_scans[0])
        kinds.add(n)
        assert (plan.n_scans, plan.radius_deg) == (n, batch.radius_deg[0])
        scans, aim_dwell = (log[:3] if n else []), log[3]
        t_aim = (scans[-1].t + batch.dwell_s / 2 if n else t_start) + lead
        if servo_fraction == 0:
            assert t_aim == pytest.approx(aim_dwell.t, abs=1e-9)  # paper timing: the lead is exact
        eph = batch.ephemeris(np.array([t_aim]))[0]
        pol.aim(StepInput(scans, prev_aims[-1], t_aim, tuple(eph), CFG.sim.beamwidth_deg, tuple(prev_aims)))
        aims = [aim_dwell] + (log[4:7] if n == 0 else [])
        pol.observe_aims(aims)
        prev_aims = aims
        for name in ("kf.s", "kf.P", "kf.q", "skips", "peak_ln", "eph_xy", "eph_v"):
            np.testing.assert_allclose(_attr(pol.batch, name), _attr(tr, name), rtol=1e-12, atol=1e-15)
    assert kinds == {0, 3}


def test_servo_moves_take_what_the_sims_timing_model_gives():
    """The env's servo move times are the simulator's (shared/physics/servo.py TimingModel), deadband aside."""
    from shared.config import MountConfig, SimConfig
    from shared.physics.servo import AxisRates, TimingModel

    sim = dataclasses.replace(CFG.sim, settle_s=0.7)
    b = ScheduleBatch(64, dataclasses.replace(CFG, servo_fraction=1.0, sim=sim), seed=2)
    b.reset()
    rng = np.random.default_rng(9)
    b.at = rng.uniform(-30, 30, size=(64, 2))
    target = b.at + rng.uniform(-2, 2, size=(64, 2)) * rng.choice([1e-5, 1.0], size=(64, 1))
    timing = TimingModel(dataclasses.replace(sim, timing="servo"))
    rates = AxisRates(*MountConfig().axis_rates).limit(timing.servo_rates)
    got = b.move_s_to(target)
    for i in range(64):
        within = np.all(np.abs(target[i] - b.at[i]) < MountConfig().deadband_deg)  # the mount does not drive
        want = 0.0 if within else timing.move_duration(b.at[i], target[i], rates)
        assert got[i] == pytest.approx(want, rel=1e-12, abs=1e-12)
    assert (got == 0).any() and (got > 1).any()
    b.servo[:] = False  # paper timing: its share of the moving period, whatever the move
    assert np.all(b.move_s_to(target) == b.move_s)


def test_servo_timing_steps_follow_the_scans_and_still_track():
    cfg = dataclasses.replace(CFG, episode_steps=100, peak_snr_db_range=None, servo_fraction=0.5)
    b = ScheduleBatch(32, cfg, seed=5)
    b.reset()
    durations, errors = [], []
    for _ in range(cfg.episode_steps):
        t0 = b.t.copy()
        errors.append(b.step(np.zeros((32, 2)))[2])
        durations.append(b.t - t0)
    d, e = np.array(durations)[20:], np.array(errors)[20:]
    paper_step = 4 * (b.move_s + b.dwell_s)
    assert np.allclose(d[:, ~b.servo], paper_step)
    servo = d[:, b.servo]
    assert servo.std() > 0.5 and servo.mean() > paper_step  # at 0.1 deg/s a scan's moves take longer
    with_eph = np.isin(b.kind, (0, 3))
    assert e[:, with_eph & b.servo].mean() < 0.03 and e[:, with_eph & ~b.servo].mean() < 0.02
    with pytest.raises(ValueError, match=r"servo_fraction = 1.5 is out of range \[0.0, 1.0\]"):
        dataclasses.replace(CFG, servo_fraction=1.5)


def test_train_takes_env_settings_and_refuses_unknown_ones_before_writing(tmp_path, monkeypatch):
    from beamlock.cli import main

    monkeypatch.setenv("BEAMLOCK_RUNS", str(tmp_path / "runs"))
    assert main(["train", "--policy", "rl", "--timesteps", "64", "--env", "nope=1", "--quiet"]) == 2
    assert not (tmp_path / "runs").exists()
    assert main(["train", "--policy", "rl", "--timesteps", "64", "--eval-every", "1000000", "--env",
                 "servo_fraction=0.5", "--env", "episode_steps=16", "--out", str(tmp_path / "m"), "--quiet"]) == 0
    card = json.loads((tmp_path / "m" / "card.json").read_text())
    assert card["env"]["servo_fraction"] == 0.5 and card["env"]["episode_steps"] == 16
