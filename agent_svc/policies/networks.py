"""The paper's feature extractor: stacked single-head self-attention over the state's elements.

Each of the observation's values is a token (embedded to d = 32, plus a learned
embedding of which value it is); two single-head scaled dot-product attention
layers (query, key, value of 32) mix them, with residual connections; each
token is reduced back to one value, and those feed the policy and value MLPs
(4 x 256, tanh).  With the 13-value observation the whole actor-critic has
about 410,000 parameters, the paper's "about 400,000".
"""

from __future__ import annotations

import math

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class SingleHeadSelfAttention(nn.Module):
    def __init__(self, d: int):
        super().__init__()
        self.q, self.k, self.v = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.scale = 1.0 / math.sqrt(d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = torch.softmax(self.q(x) @ self.k(x).transpose(-1, -2) * self.scale, dim=-1)
        return w @ self.v(x)


class SelfAttentionExtractor(BaseFeaturesExtractor):
    def __init__(self, observation_space: spaces.Box, d_model: int = 32, layers: int = 2):
        n = int(observation_space.shape[0])
        super().__init__(observation_space, features_dim=n)
        self.embed = nn.Linear(1, d_model)
        self.position = nn.Parameter(torch.randn(n, d_model) * 0.1)
        self.attention = nn.ModuleList(SingleHeadSelfAttention(d_model) for _ in range(layers))
        self.reduce = nn.Linear(d_model, 1)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        x = self.embed(observations.unsqueeze(-1)) + self.position
        for layer in self.attention:
            x = x + layer(x)
        return self.reduce(x).squeeze(-1)


def paper_policy_kwargs() -> dict:
    return {"features_extractor_class": SelfAttentionExtractor,
            "features_extractor_kwargs": {"d_model": 32, "layers": 2},
            "net_arch": {"pi": [256] * 4, "vf": [256] * 4}, "activation_fn": nn.Tanh,
            "share_features_extractor": True}


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
