"""Diffusion-step embeddings."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def sinusoidal_embedding(timesteps: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Transformer-style sinusoidal embedding of integer or real steps: (B,) -> (B, dim)."""
    if dim % 2:
        raise ValueError(f"sinusoidal embedding size must be even, got {dim}")
    half = dim // 2
    frequencies = torch.exp(-math.log(max_period) * torch.arange(half, device=timesteps.device) / half)
    angles = timesteps.float().unsqueeze(-1) * frequencies
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class DiffusionStepEncoder(nn.Module):
    """Sinusoidal embedding of the diffusion step followed by a 2-layer MLP: (B,) -> (B, out_dim)."""

    def __init__(self, out_dim: int, sinusoidal_dim: int | None = None):
        super().__init__()
        self.sinusoidal_dim = sinusoidal_dim or out_dim
        self.mlp = nn.Sequential(
            nn.Linear(self.sinusoidal_dim, 4 * out_dim), nn.SiLU(), nn.Linear(4 * out_dim, out_dim)
        )

    def forward(self, timesteps: Tensor) -> Tensor:
        return self.mlp(sinusoidal_embedding(timesteps, self.sinusoidal_dim))
