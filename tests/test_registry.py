"""The model registry on the (in-memory) bus, loading models from it, and switching models mid-session."""

from __future__ import annotations

import pytest

from conftest import SITE, Collector, scenario_file, wait_until
from beamlock.client import run_track
from services.control import start_track
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentModel, Command, ModelBlob, ModelList, ModelQuery, Reply
from shared.scenario import load_scenario
from shared.paths import models_dir
from trainer_svc.registry import MODELS, ModelRegistry, RegistryError

KEYS = Keys(SITE)


def test_registry_lists_the_shipped_models_with_their_cards():
    reg = ModelRegistry()
    assert {"rl", "rl-paper"} <= set(reg.names())
    rows = {r["name"]: r for r in reg.list()}
    assert rows["rl"]["timesteps"] > 0 and "mae_deg" in rows["rl"]["eval"]
    assert reg.weights("rl") == (MODELS / "rl" / "policy.pt").read_bytes()
    with pytest.raises(RegistryError, match="unknown model 'nope'; known: .*rl"):
        reg.weights("nope")
    with pytest.raises(RegistryError):
        reg.card("../etc")


@pytest.fixture(scope="module")
def stack(module_memory):
    m = module_memory
    m.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris", "agent", "trainer"):
        m.service(name)
    return m


def test_models_are_listed_and_fetched_over_the_bus(stack):
    bus = stack.bus("registry-test")
    listing = bus.request(KEYS.query("trainer", "models"))
    assert isinstance(listing, ModelList) and {"rl", "rl-paper"} <= {m["name"] for m in listing.models}
    blob = bus.request(KEYS.query("trainer", "model"), ModelQuery(name="rl"))
    assert isinstance(blob, ModelBlob) and blob.weights == (MODELS / "rl" / "policy.pt").read_bytes()
    missing = bus.request(KEYS.query("trainer", "model"), ModelQuery(name="nope"))
    assert isinstance(missing, Reply) and not missing.accepted and "unknown model" in missing.reason
    bus.close()


@pytest.mark.slow
def test_a_model_from_the_registry_tracks_like_the_same_model_from_its_file(stack, tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:30:00+07:00"})
    sc = load_scenario(path)
    s = stack.transport()
    from_file = run_track(s, sc, "rl", 7, show_status=False, model=str(MODELS / "rl"))
    from_registry = run_track(s, sc, "rl", 7, show_status=False, model="registry:rl")
    assert from_file["phase"] == from_registry["phase"] == "DONE"
    for k in ("mae_deg", "max_deg", "steps", "sim_s"):
        assert from_file[k] == from_registry[k], k


def test_bad_models_are_refused_and_the_session_keeps_its_model(stack, tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-22T01:00:00+07:00"})
    sc = load_scenario(path)
    bus = stack.bus("switch-test")
    s = bus.transport
    # Unknown names and unusable files are refused at start...
    for bad in ("registry:nope", str(tmp_path / "missing")):
        with pytest.raises(Exception, match="unknown model|no model file"):
            start_track(bus, sc, "rl", 1, "bad-start", model=bad)
    # ...and mid-session, where the session goes on with the model it had.
    steps = Collector(s, KEYS.tm("agent", "step"))
    start_track(bus, sc, "rl", 1, "switch-test")
    steps.wait_for(lambda m: m.session_id == "switch-test" and m.step >= 5, timeout=60, what="five steps")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "policy.pt").write_bytes(b"not a model")
    for bad, why in (("registry:nope", "unknown model"), (str(junk), "not a beamlock policy file"),
                     (str(MODELS / "rl-paper"), "was trained in the env's 'paper' mode; the session's 'rl' runs 'scheduled' models")):
        r = bus.request(KEYS.cmd("agent", "model"), AgentModel(model=bad))
        assert isinstance(r, Reply) and not r.accepted and why in r.reason, (bad, r.reason)
    r = bus.request(KEYS.cmd("agent", "model"), AgentModel(model="registry:rl"))
    assert r.accepted, r.reason
    n = len([m for m in steps.items if m.session_id == "switch-test"])
    steps.wait_for(lambda m: m.session_id == "switch-test" and m.step >= n + 3, timeout=60, what="more steps")
    bus.request(KEYS.cmd("agent", "stop"), Command(commander=bus.src))
    steps.close()
    bus.close()


def test_registry_models_are_cached_in_the_agents_folder_once(stack, tmp_path):
    from shared.paths import sessions_dir

    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:10:00+07:00"})
    sc = load_scenario(path)
    s = stack.transport()
    bus = stack.bus("cache-test")
    # The test before leaves its session running: end it first (the agent takes one session at a time).
    bus.request(KEYS.cmd("agent", "stop"), Command(commander=bus.src))
    wait_until(lambda: bus.request(KEYS.state("agent")).state["phase"] in ("IDLE", "DONE", "STOPPED", "ERROR"), 60,
               "no session running")
    for _ in range(2):
        assert run_track(s, sc, "rl", 3, show_status=False, model="registry:rl")["phase"] == "DONE"
    cached = [p for p in (sessions_dir() / ".models").iterdir() if p.name.startswith("rl-")]
    assert len(cached) == 1 and (cached[0] / "policy.pt").read_bytes() == (MODELS / "rl" / "policy.pt").read_bytes()
    with pytest.raises(Exception, match="is not a model name"):
        start_track(bus, sc, "rl", 1, "bad-name", model="registry:../rl", preempt=True)
    bus.close()


def test_a_registered_model_goes_to_the_registrys_folder_never_into_the_shipped_models(tmp_path):
    """Before, the farm's models landed in the repository's models/ as untracked folders."""
    own = tmp_path / "registry"
    reg = ModelRegistry(own)
    shipped_before = sorted(p.name for p in MODELS.iterdir())
    path = reg.register("farm-1", {"policy": "rl", "timesteps": 8}, b"weights")
    assert path == own / "farm-1" and (own / "farm-1" / "policy.pt").read_bytes() == b"weights"
    assert sorted(p.name for p in MODELS.iterdir()) == shipped_before
    # One name space: the shipped and the registered are listed together, and a shipped name is not taken.
    assert {"rl", "rl-paper", "farm-1"} <= set(reg.names())
    assert reg.weights("farm-1") == b"weights" and reg.weights("rl") == (MODELS / "rl" / "policy.pt").read_bytes()
    with pytest.raises(RegistryError, match="'rl' is already registered .a shipped model"):
        reg.register("rl", {"policy": "rl"}, b"x")
    assert not (own / "rl").exists()
    # The default folder is $BEAMLOCK_MODELS (tests/conftest.py points it under tmp_path).
    assert ModelRegistry().root == models_dir() and models_dir() != MODELS


def test_a_refused_model_switch_says_so_once(memory):
    """Before: "model not used: model not switched: ..."; now who refused, and why, once."""
    from services.control import ClientError
    from services.training import use_model

    memory.service("agent")
    with pytest.raises(ClientError) as info:
        use_model(memory.bus("cli"), "rl")
    assert str(info.value) == "agent: no session running"


def test_the_shipped_models_show_their_held_out_median_and_lost_episodes():
    """`model list` showed rl at 3.6241 (the mean over 16 held-out episodes, one of which lost its target)
    where `jobs` showed 0.03: now each table shows the median over the episodes and the episodes lost."""
    from beamlock.training_cli import EVAL_COLUMNS, _median_lost
    from services.training import held_out

    rows = {r["name"]: r for r in ModelRegistry().list()}
    rl = rows["rl"]["eval"]
    assert rl["lost"] == 1 and rl["episodes"] == 16 and rl["median_mae_deg"] < 0.05 < rl["mae_deg"]
    assert _median_lost(rl) == (f"{rl['median_mae_deg']:.4f}", "1/16") and EVAL_COLUMNS[0] == "median MAE deg"
    assert held_out(rl) == f"median MAE {rl['median_mae_deg']:.4f} deg, 1/16 episodes lost"
    assert held_out({"mae_deg": 0.5}) == "mean MAE 0.5000 deg"  # a card from before the median: said as a mean
    for name in ("rl-fit", "rl-paper"):
        assert rows[name]["eval"]["median_mae_deg"] > 0 and rows[name]["eval"]["episodes"] == 16
