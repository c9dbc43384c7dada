"""The fixed topology of a batch of graphs, and the masks / degrees derived from it once per forward pass."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class GraphStructure:
    """One topology shared by every graph of a batch, plus an optional node mask for padded graphs.

    ``edge_index[0]`` is the source j, ``edge_index[1]`` the target i of the message j -> i; an undirected
    edge must be listed in both directions. With ``node_mask`` (B, N) bool, edges touching a masked node
    carry no message and masked nodes are left out of degrees and pooling.
    """

    edge_index: Tensor  # (2, E) int64
    num_nodes: int
    node_mask: Tensor | None = None  # (B, N) bool

    def __post_init__(self):
        if self.edge_index.ndim != 2 or self.edge_index.shape[0] != 2:
            raise ValueError(f"edge_index must have shape (2, E), got {tuple(self.edge_index.shape)}")
        if self.edge_index.numel() and int(self.edge_index.max()) >= self.num_nodes:
            raise ValueError(f"edge_index refers to node {int(self.edge_index.max())} of a {self.num_nodes}-node graph")
        self.source, self.target = self.edge_index[0], self.edge_index[1]
        if self.node_mask is None:
            self.edge_mask = None  # every edge active
            degree = torch.zeros(self.num_nodes, device=self.edge_index.device)
            degree.index_add_(0, self.target, torch.ones_like(self.target, dtype=degree.dtype))
            self.inv_degree = (1.0 / degree.clamp(min=1.0)).view(1, -1, 1)  # (1, N, 1)
        else:
            mask = self.node_mask.bool()
            edge_mask = (mask[:, self.source] & mask[:, self.target]).float()  # (B, E)
            degree = torch.zeros(mask.shape, device=mask.device, dtype=edge_mask.dtype)
            degree.index_add_(1, self.target, edge_mask)
            self.edge_mask = edge_mask.unsqueeze(-1)  # (B, E, 1)
            self.inv_degree = (1.0 / degree.clamp(min=1.0)).unsqueeze(-1)  # (B, N, 1)

    def aggregate(self, edge_values: Tensor) -> Tensor:
        """Mean over each node's incoming edges: (B, E, ...) -> (B, N, ...). Nodes with no edge get 0."""
        if self.edge_mask is not None:
            edge_values = edge_values * self.edge_mask.view(self.edge_mask.shape + (1,) * (edge_values.ndim - 3))
        out = edge_values.new_zeros((edge_values.shape[0], self.num_nodes) + edge_values.shape[2:])
        out.index_add_(1, self.target, edge_values)
        return out * self.inv_degree.view(self.inv_degree.shape + (1,) * (edge_values.ndim - 3))

    def mask_nodes(self, node_values: Tensor) -> Tensor:
        """Zero the masked nodes of (B, N, ...) values (identity without a mask)."""
        if self.node_mask is None:
            return node_values
        return node_values * self.node_mask.view(self.node_mask.shape + (1,) * (node_values.ndim - 2)).to(
            node_values.dtype
        )


def masked_mean_pool(node_values: Tensor, node_mask: Tensor | None = None) -> Tensor:
    """Mean over the (unmasked) nodes: (B, N, D) -> (B, D)."""
    if node_mask is None:
        return node_values.mean(dim=1)
    weights = node_mask.to(node_values.dtype).unsqueeze(-1)
    return (node_values * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)
