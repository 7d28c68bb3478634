"""`rl-paper` and `rl`: trained PPO policies acting through their codec (shared/codec.py).

The live agent and the training environment decode the action and encode the
observation with the same codec: the scan circle is centred on the previous aim,
the action moves the aim (`rl-paper`) or corrects the fit tracker's prediction
(`rl`, whose fit tracker is the environment's batched one, agent_svc.policies.fit,
with n = 1) and sets the next scan radius.  A model's codec comes from the env section
of the card.json beside its policy file (its defaults where there is none), so a
model trained at another scale runs at the scale it learned.
"""

from __future__ import annotations

import json
import pickle
import types
from pathlib import Path

import numpy as np

from agent_svc.policies.base import ScanPlan, StepInput
from agent_svc.policies.conscan import DOUBTLESS, ConscanPolicy
from shared.codec import CODECS, Codec, from_card
from shared.physics.observation import ObservationBuilder

# Where classes that policy files name have moved since (SB3 pickles the extractor's import path).
MOVED_MODULES = {"trainer_svc.networks": "agent_svc.policies.networks"}


class ModelError(ValueError):
    """A model file that cannot be used (missing, corrupt, wrong shape, another policy's card)."""


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        return super().find_class(MOVED_MODULES.get(module, module), name)


# torch.load's pickle_module: pickle, with the Unpickler that finds moved classes.
_PICKLE = types.SimpleNamespace(__name__="pickle", Unpickler=_Unpickler,
                                load=lambda file, **kwargs: _Unpickler(file, **kwargs).load())


def policy_file(path: str | Path) -> Path:
    """The weights file of a model: the path itself, or policy.pt in a model directory."""
    p = Path(path)
    if p.is_dir():
        p = p / "policy.pt"
    if not p.is_file():
        raise ModelError(f"no model file at {p}")
    return p


def load_policy(path: str | Path, builder: ObservationBuilder):
    """An SB3 ActorCriticPolicy from a weights file saved by trainer_svc.train.save_policy, built as
    SB3's BasePolicy.load builds it, for observations of the builder's size."""
    p = policy_file(path)
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    try:
        saved = torch.load(p, map_location="cpu", pickle_module=_PICKLE, weights_only=False)
        policy = ActorCriticPolicy(**saved["data"])
        policy.load_state_dict(saved["state_dict"])
    except Exception as exc:
        raise ModelError(f"{p} is not a beamlock policy file: {type(exc).__name__}: {exc}") from None
    shape = getattr(policy.observation_space, "shape", None)
    if shape != (builder.size,):
        raise ModelError(f"{p} expects observations of shape {shape}, this policy builds ({builder.size},)")
    policy.set_training_mode(False)
    torch.set_num_threads(1)
    return policy


TRAINED_BEAMWIDTH_DEG = 2.0  # the training environment's default beam: a card that names none had it


def model_codec(path: str | Path, mode: str, beamwidth_deg: float | None = None) -> Codec:
    """The codec a model was trained with: its card's env section (card.json beside the policy file),
    the defaults of `mode` without one; a card of another mode or with wrong values is a ModelError.
    Given the beam the model will observe, the codec is scaled from the beam it was trained on
    (Codec.scaled), so a model trained on a 2 deg beam scans a 0.18 deg one at the same widths."""
    card_path, card = read_card(path)
    try:
        codec = from_card(card, mode)
        env = card.get("env", {}) if isinstance(card, dict) else {}
        sim = env.get("sim", {}) if isinstance(env, dict) else {}
        trained = sim.get("beamwidth_deg", TRAINED_BEAMWIDTH_DEG) if isinstance(sim, dict) else TRAINED_BEAMWIDTH_DEG
        if beamwidth_deg is not None and beamwidth_deg != trained:
            codec = codec.scaled(float(beamwidth_deg) / float(trained))
        return codec
    except (ValueError, TypeError) as exc:
        raise ModelError(f"{card_path}: {exc}") from None


def read_card(path: str | Path) -> tuple[Path, object]:
    """(where, what) of the card.json beside a model's policy file: its parsed JSON, {} where there is
    none; a model that is missing or a card that is not JSON is a ModelError."""
    card_path = policy_file(path).parent / "card.json"
    try:
        return card_path, (json.loads(card_path.read_text()) if card_path.is_file() else {})
    except ValueError as exc:  # JSONDecodeError is a ValueError
        raise ModelError(f"{card_path}: {exc}") from None


def load_model(path: str | Path, mode: str, beamwidth_deg: float | None = None):
    """(network, codec) of a model for a policy of `mode`: the weights are checked first (the file,
    its observation size, which is the mode's at any scale), then the card."""
    net = load_policy(path, CODECS[mode]().builder)
    return net, model_codec(path, mode, beamwidth_deg)


class RLPolicy:
    """`rl-paper`: the paper's protocol; the action moves the aim from the previous aim."""

    needs_ephemeris = False
    mode = "paper"

    def __init__(self, model_path: str | Path, name: str = "rl-paper", setup=None):
        self.name = name
        self.beamwidth_deg = beamwidth_deg = setup.beamwidth_deg if setup else None
        self.net, self.codec = load_model(model_path, self.mode, beamwidth_deg)
        self.pred: np.ndarray | None = None  # the fit tracker's, where one runs inside
        self.reset(0.0, 0.0, 0.0)

    @property
    def max_scan_radius_deg(self) -> float:
        return self.codec.largest_radius_deg

    def swap_model(self, model_path: str | Path) -> None:
        """Use another model, at the scale its card declares, from the next step on; a bad file or
        card leaves the current model in place."""
        self.net, self.codec = load_model(model_path, self.mode, self.beamwidth_deg)
        self.norm = self.norm.with_floor(self.codec.signal_floor)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        self.aim_xy = (x_deg, y_deg)
        self.prev_step_uv = np.zeros(2)
        self.radius_factor = self.codec.initial_radius_factor
        self.norm = self.codec.normaliser(1)

    def scan_plan(self, t_scan):
        return ScanPlan(self.aim_xy[0], self.aim_xy[1], float(self.codec.radius_deg(self.radius_factor)))

    def observe(self, step: StepInput) -> np.ndarray:
        """This step's observation (1, size), the signal normaliser updated with its levels."""
        levels = np.array([[d.snr_linear for d in step.scans]])
        prev = step.previous_aim.snr_linear if step.previous_aim else float(levels.mean())
        return self.codec.encode(np.array([self.aim_xy]), np.array([[(d.x_deg, d.y_deg) for d in step.scans]]),
                                 levels, np.array([prev]), self.norm, self.prev_step_uv[None],
                                 np.array([self.radius_factor]), **self._fit_inputs(step))

    def _fit_inputs(self, step: StepInput) -> dict:
        """The fit tracker's part of the observation: none in the paper's protocol."""
        return {}

    def aim(self, step: StepInput):
        obs = self.observe(step)
        action, _ = self.net.predict(obs, deterministic=True)
        d = self.codec.decode(np.reshape(action, (1, 3)), np.array([self.aim_xy]), self.pred)
        self.aim_xy = (float(d.aim[0, 0]), float(d.aim[0, 1]))
        self.prev_step_uv = d.prev_step_uv[0]
        self.radius_factor = float(d.radius_factor[0])
        return self.aim_xy

    def estimate(self):
        return self.aim_xy


class AssistedRLPolicy(RLPolicy):
    """`rl`: the fit tracker runs inside; the network corrects its prediction (by up to the codec's
    residual_deg) and chooses the scan radius in its radius_range_deg.  No ephemeris is needed
    beyond the starting point, as for `fit`."""

    mode = "assisted"

    def __init__(self, model_path: str | Path, name: str = "rl", setup=None):
        from agent_svc.policies.fit import FitBatch, FitSettings, ln_noise_sd

        # The training environment's tracker with n = 1, so the dish computes what training saw.
        self.fit = FitBatch(1, FitSettings(ln_noise_sd=ln_noise_sd(setup.snr_acc if setup else 0.95)))
        super().__init__(model_path, name=name, setup=setup)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        super().reset(x_deg, y_deg, t, velocity)
        self.fit.reset(np.array([[x_deg, y_deg]]), np.array([t]), np.array([velocity], dtype=float))

    def _fit_inputs(self, step: StepInput) -> dict:
        self.pred = self.fit.aim_step(step)
        return {"pred": self.pred, "velocity": self.fit.velocity}


def declared_mode(path: str | Path) -> str | None:
    """The env mode a model's card names, or None where it names none; a missing model or unreadable
    card is a ModelError."""
    _, card = read_card(path)
    env = card.get("env") if isinstance(card, dict) else None
    mode = env.get("mode") if isinstance(env, dict) else None
    return mode if isinstance(mode, str) else None


def learned_policy(path: str | Path, name: str, modes: tuple[str, ...], setup) -> "RLPolicy | ScheduledRLPolicy":
    """The live policy `name` of a model: the class of the env mode its card names (modes[0] for a
    card that names none, as the models before modes were), which must be one of `modes`; set up
    as `setup` (agent_svc.policies.PolicySetup) says.  A missing model, an unreadable card or a
    mode the name does not run is a ModelError."""
    mode = declared_mode(path) or modes[0]
    if mode not in modes:
        raise ModelError(f"{path} was trained in the env's {mode!r} mode; {name!r} runs {', '.join(modes)} models")
    return LIVE[mode](path, name, setup)


class ScheduledRLPolicy(ConscanPolicy):
    """`rl`: the conscan tracker estimates and the network schedules its scans (the radius, and
    whether to scan at all): shared/codec.py ScheduleCodec.  The tracker is the training
    environment's ConscanBatch with n = 1, set up for this dish as `conscan` is (the scenario's
    widest scan, its beam and measuring accuracy), so the dish computes what training saw."""

    mode = "scheduled"

    def __init__(self, model_path: str | Path, name: str = "rl", setup=None):
        from agent_svc.policies import PolicySetup
        from agent_svc.policies.fit import ln_noise_sd

        setup = setup or PolicySetup(scan_radius_deg=1.0)
        self.name = name
        self.beamwidth_deg = setup.beamwidth_deg or TRAINED_BEAMWIDTH_DEG
        self.net, self.codec = load_model(model_path, self.mode)
        # The receiver's noise counted only where the model's tracker counted it in training.
        super().__init__(scan_radius_deg=setup.scan_radius_deg, ln_noise_sd=ln_noise_sd(setup.snr_acc),
                         beamwidth_deg=self.beamwidth_deg,
                         samples_per_dwell=setup.samples_per_dwell if self.codec.receiver_noise else None,
                         **({} if setup.doubt else DOUBTLESS))
        self.steps = 0

    def swap_model(self, model_path: str | Path) -> None:
        """Use another scheduled model from the next step on; a bad file or card leaves this one."""
        self.net, self.codec = load_model(model_path, self.mode)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        super().reset(x_deg, y_deg, t, velocity)
        self.steps = 0

    def scan_plan(self, t_scan):
        t = np.array([t_scan], dtype=float)
        costs = self.batch.scan_costs(t)
        obs = self.codec.features(self.batch, costs, np.array([self.steps]), self.beamwidth_deg)
        action, _ = self.net.predict(obs, deterministic=True)
        radius_scale, skip_scale = self.codec.decode(action)
        x, y, radius, n_scans = self.batch.scan_plan(t, radius_scale, skip_scale, costs)
        self.steps += 1
        return ScanPlan(float(x[0]), float(y[0]), float(radius[0]), n_scans=int(n_scans[0]))


LIVE = {RLPolicy.mode: RLPolicy, AssistedRLPolicy.mode: AssistedRLPolicy, ScheduledRLPolicy.mode: ScheduledRLPolicy}
