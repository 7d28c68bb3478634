"""Each policy, codec, mount driver and IQ source is declared once, with its name and its factory;
every list of them (CLI choices, bench's default, plots, the viewer, configuration choices) is
derived from that declaration."""

from __future__ import annotations

import argparse

import pytest

from shared.protocol import policies
from shared.codec import CODECS, codec_from_env
from shared.config import MOUNT_DRIVERS, RECEIVER_SOURCES, ConfigError, MountConfig, ReceiverConfig


def test_every_policy_name_has_one_factory_and_every_list_is_the_registrys():
    from agent_svc.policies import FACTORIES, UnknownPolicyError, make_policy
    from beamlock import bench, plots
    from viewer_svc.control import POLICIES as VIEWER_POLICIES

    assert tuple(FACTORIES) == policies.NAMES == bench.POLICIES == VIEWER_POLICIES
    assert set(plots.COLOURS) >= set(policies.NAMES)
    assert set(policies.CLASSICAL) | set(policies.LEARNED) == set(policies.NAMES)
    assert "conscan" in policies.CLOSED_LOOP and policies.OPEN_LOOP == ("program",)
    for name in policies.CLASSICAL:
        assert make_policy(name, 1.0).name == name
    with pytest.raises(UnknownPolicyError, match="known: " + ", ".join(policies.NAMES)):
        make_policy("nope", 1.0)


def _choices(parser: argparse.ArgumentParser, command: str, flag: str):
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return tuple(next(a for a in sub._actions if flag in a.option_strings).choices)


def test_the_cli_offers_the_registrys_policies_and_bench_refuses_an_unknown_one(capfd):
    from beamlock.cli import build_parser, main

    parser = build_parser()
    assert _choices(parser, "track", "--policy") == _choices(parser, "up", "--policy") == policies.NAMES
    assert main(["bench", "--policies", "fit,nope", "--quiet"]) == 2
    assert "unknown policy nope; known: " + ", ".join(policies.NAMES) in capfd.readouterr().err


def test_every_env_mode_has_a_codec_a_batch_and_a_live_policy():
    from agent_svc.policies.rl import LIVE
    from trainer_svc.env import EnvConfig
    from trainer_svc.gym_env import BATCHES, action_space, make_batch

    assert set(CODECS) == set(BATCHES) == set(LIVE)
    learned_modes = {m for p in policies.POLICIES for m in p.learned_modes}
    assert learned_modes == set(CODECS)
    for mode, cls in CODECS.items():
        cfg = EnvConfig(mode=mode)  # each mode's own default reward
        assert cfg.reward == cls.rewards[0]
        batch = make_batch(2, cfg, seed=0)
        assert isinstance(batch.codec, cls) and action_space(batch).shape == (cls.action_size,)
        assert codec_from_env({"mode": mode}) == cls(**cls.LEGACY)  # a card without the later fields
    with pytest.raises(ValueError, match="mode = 'nope' is not one of 'paper', 'assisted', 'scheduled'"):
        EnvConfig(mode="nope")


def test_every_driver_and_source_name_has_its_factory_and_the_configuration_offers_only_those():
    from mount_svc.drivers import DRIVERS
    from sdr_svc.sources import SOURCES, describe

    assert tuple(DRIVERS) == MOUNT_DRIVERS and tuple(SOURCES) == RECEIVER_SOURCES
    assert describe("sim", ReceiverConfig()) == "beamlock simulator (sim_svc)"
    from shared.config import load_config

    with pytest.raises(ConfigError, match="driver"):
        load_config(data={"mount": {"driver": "nope"}})
    assert MountConfig().driver in DRIVERS
