"""`rl-paper` and `rl`: trained PPO policies acting through the shared observation builders.

The live agent and the training environment build the observation with the
same ObservationBuilder and SignalNormaliser (shared/observation.py): the scan
circle is centred on the previous aim, the action moves the aim by up to
max_step in sky offsets and sets the next scan radius.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agent_svc.policies.base import ScanPlan, StepInput
from shared import coords
from shared.observation import ASSISTED_OBSERVATION, PAPER_OBSERVATION, ObservationBuilder, SignalNormaliser
from shared.paths import ROOT

MODELS = ROOT / "models"


class ModelError(ValueError):
    """A model file that cannot be used (missing, corrupt, wrong shape)."""


def load_policy(path: str | Path, builder: ObservationBuilder = PAPER_OBSERVATION):
    """An SB3 ActorCriticPolicy from a weights file saved by trainer_svc.train.save_policy."""
    p = Path(path)
    if p.is_dir():
        p = p / "policy.pt"
    if not p.is_file():
        raise ModelError(f"no model file at {p}")
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    import trainer_svc.networks  # noqa: F401  the extractor class the file refers to

    try:
        policy = ActorCriticPolicy.load(str(p), device="cpu")
    except Exception as exc:
        raise ModelError(f"{p} is not a beamlock policy file: {type(exc).__name__}: {exc}") from None
    shape = getattr(policy.observation_space, "shape", None)
    if shape != (builder.size,):
        raise ModelError(f"{p} expects observations of shape {shape}, this policy builds ({builder.size},)")
    policy.set_training_mode(False)
    torch.set_num_threads(1)
    return policy


class RLPolicy:
    needs_ephemeris = False

    def __init__(self, model_path: str | Path, name: str = "rl-paper", max_radius_deg: float = 1.0,
                 max_step_deg: float = 1.0, min_radius_factor: float = 0.05,
                 builder: ObservationBuilder = PAPER_OBSERVATION):
        self.name = name
        self.builder = builder
        self.net = load_policy(model_path, builder)
        self.max_radius, self.max_step, self.min_factor = max_radius_deg, max_step_deg, min_radius_factor
        self.max_scan_radius_deg = max_radius_deg
        self.reset(0.0, 0.0, 0.0)

    def swap_model(self, model_path: str | Path) -> None:
        """Use another model from the next step on; a bad file leaves the current one in place."""
        self.net = load_policy(model_path, self.builder)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        self.aim_xy = (x_deg, y_deg)
        self.prev_step_uv = np.zeros(2)
        self.radius_factor = 1.0
        self.norm = SignalNormaliser(1)

    def scan_plan(self, t_scan):
        return ScanPlan(self.aim_xy[0], self.aim_xy[1], self.max_radius * self.radius_factor)

    def _paper_args(self, step: StepInput) -> tuple:
        """The paper's 13 values' inputs: scan offsets from the centre, normalised levels, last move."""
        cx, cy = self.aim_xy
        u, v = coords.local_offsets(cx, cy, np.array([d.x_deg for d in step.scans]),
                                    np.array([d.y_deg for d in step.scans]))
        levels = np.array([[d.snr_linear for d in step.scans]])
        prev = step.previous_aim.snr_linear if step.previous_aim else float(levels.mean())
        self.norm.update(levels)
        self.norm.update(np.array([[prev]]))
        return (np.stack([u, v], axis=-1)[None], self.norm(levels), self.prev_step_uv[None],
                self.norm(np.array([prev])), np.array([self.radius_factor]))

    def observe(self, step: StepInput) -> np.ndarray:
        return self.builder.build(*self._paper_args(step))

    def _base(self) -> tuple[float, float]:
        """What the action's displacement is relative to: the previous aim (the paper's protocol)."""
        return self.aim_xy

    def aim(self, step: StepInput):
        obs = self.observe(step)
        action, _ = self.net.predict(obs, deterministic=True)
        a = np.clip(np.asarray(action, dtype=float).reshape(3), -1.0, 1.0)
        bx, by = self._base()
        duv = a[:2] * self.step_scale
        x, y = coords.from_local_offsets(bx, by, duv[0], duv[1])
        u, v = coords.local_offsets(self.aim_xy[0], self.aim_xy[1], x, y)
        self.prev_step_uv = np.array([float(u), float(v)])
        self.aim_xy = (float(x), float(y))
        self.radius_factor = float(np.clip((a[2] + 1) / 2, self.min_factor, 1.0))
        return self.aim_xy

    @property
    def step_scale(self) -> float:
        return self.max_step

    def estimate(self):
        return self.aim_xy


class AssistedRLPolicy(RLPolicy):
    """`rl`: the fit tracker runs inside; the network corrects its prediction (by up to
    residual_deg) and chooses the scan radius in radius_range_deg.  No ephemeris is needed
    beyond the starting point, as for `fit`."""

    def __init__(self, model_path: str | Path, name: str = "rl", residual_deg: float = 0.05,
                 radius_range_deg: tuple[float, float] = (0.5, 1.8), snr_acc: float = 0.95):
        from agent_svc.policies.fit import FitPolicy, ln_noise_sd

        self.residual_deg = residual_deg
        self.radius_range = radius_range_deg
        self.fit = FitPolicy(ln_noise_sd=ln_noise_sd(snr_acc))
        self._pred = (0.0, 0.0)
        super().__init__(model_path, name=name, max_radius_deg=radius_range_deg[1], builder=ASSISTED_OBSERVATION)

    def reset(self, x_deg, y_deg, t, velocity=(0.0, 0.0)):
        super().reset(x_deg, y_deg, t, velocity)
        self.radius_factor = 0.5
        self.fit.reset(x_deg, y_deg, t, velocity)

    def scan_plan(self, t_scan):
        lo, hi = self.radius_range
        return ScanPlan(self.aim_xy[0], self.aim_xy[1], lo + self.radius_factor * (hi - lo))

    def observe(self, step: StepInput) -> np.ndarray:
        self._pred = self.fit.aim(step)
        cx, cy = self.aim_xy
        pu, pv = coords.local_offsets(cx, cy, self._pred[0], self._pred[1])
        vx, vy = self.fit.kf.velocity
        vel_uv = np.array([[vx, vy * np.cos(np.radians(cx))]])
        return self.builder.build_assisted(*self._paper_args(step), np.array([[pu, pv]]), vel_uv)

    def _base(self) -> tuple[float, float]:
        return self._pred

    @property
    def step_scale(self) -> float:
        return self.residual_deg
