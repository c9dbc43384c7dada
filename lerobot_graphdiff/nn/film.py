"""Feature-wise linear modulation (FiLM), generated per graph from a graph embedding."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass
class FiLM:
    """Per-graph FiLM parameters for L layers: ``scale`` and ``bias`` of shape (B, L, D)."""

    scale: Tensor
    bias: Tensor

    def layer(self, index: int) -> tuple[Tensor, Tensor]:
        return self.scale[:, index], self.bias[:, index]

    def repeat_interleave(self, repeats: int) -> FiLM:
        """Each graph's parameters repeated ``repeats`` times along the batch: (B, L, D) -> (B * repeats, L, D)."""
        return FiLM(self.scale.repeat_interleave(repeats, 0), self.bias.repeat_interleave(repeats, 0))


def apply_film(h: Tensor, scale: Tensor, bias: Tensor) -> Tensor:
    """Modulate node features h (B, N, D) by one graph's (B, D) scale and bias: h * (1 + scale) + bias."""
    return h * (1.0 + scale.unsqueeze(1)) + bias.unsqueeze(1)


class FiLMGenerator(nn.Module):
    """(B, D_graph) graph embedding [+ (B, D_cond) condition] -> :class:`FiLM` for ``num_layers`` layers of width D.

    Every graph gets parameters computed from its own embedding only (the reference code mixed them across
    the batch by a reshape).
    """

    def __init__(self, graph_dim: int, hidden_dim: int, num_layers: int, condition_dim: int = 0):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"FiLMGenerator needs num_layers >= 1, got {num_layers}")
        self.hidden_dim = hidden_dim
        self.num_layers = num_layers
        self.condition_dim = condition_dim
        self.mlp = nn.Sequential(nn.SiLU(), nn.Linear(graph_dim + condition_dim, 2 * num_layers * hidden_dim))

    def forward(self, graph_embedding: Tensor, condition: Tensor | None = None) -> FiLM:
        if (condition is None) != (self.condition_dim == 0):
            raise ValueError(f"FiLMGenerator built with condition_dim={self.condition_dim}: pass a condition iff > 0")
        inputs = graph_embedding if condition is None else torch.cat([graph_embedding, condition], dim=-1)
        params = self.mlp(inputs).view(inputs.shape[0], self.num_layers, 2, self.hidden_dim)
        return FiLM(scale=params[:, :, 0], bias=params[:, :, 1])
