"""The fixed topology of a batch of graphs, and the masks / degrees derived from it once per forward pass.

Scene graphs are small (10-21 nodes, a few dozen edges), so gathering node values onto edges and averaging
messages back onto nodes are done as products with dense (E, N) / (N, E) incidence matrices: on CPU their
backward is a matrix product too, where indexing's backward (index_put / index_add) cost ~15 % of a GraphDDPM
training step.
"""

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
        nodes = torch.arange(self.num_nodes, device=self.edge_index.device)
        self._source_incidence = (self.source.unsqueeze(1) == nodes).float()  # (E, N): edge e starts at node n
        self._target_incidence = (self.target.unsqueeze(1) == nodes).float()  # (E, N): edge e ends at node n
        self._relative_incidence = self._target_incidence - self._source_incidence
        self._incoming = self._target_incidence.T.contiguous()  # (N, E)
        if self.node_mask is None:
            self.edge_mask = None  # every edge active
            degree = self._target_incidence.sum(0)
            self.inv_degree = (1.0 / degree.clamp(min=1.0)).view(1, -1, 1)  # (1, N, 1)
        else:
            mask = self.node_mask.bool()
            edge_mask = (mask[:, self.source] & mask[:, self.target]).float()  # (B, E)
            degree = edge_mask @ self._target_incidence  # (B, N)
            self.edge_mask = edge_mask.unsqueeze(-1)  # (B, E, 1)
            self.inv_degree = (1.0 / degree.clamp(min=1.0)).unsqueeze(-1)  # (B, N, 1)

    def at_sources(self, node_values: Tensor) -> Tensor:
        """Each edge's source value: (B, N, ...) -> (B, E, ...), i.e. ``node_values[:, source]``."""
        return _incidence_product(self._source_incidence, node_values)

    def at_targets(self, node_values: Tensor) -> Tensor:
        """Each edge's target value: (B, N, ...) -> (B, E, ...), i.e. ``node_values[:, target]``."""
        return _incidence_product(self._target_incidence, node_values)

    def relative(self, node_values: Tensor) -> Tensor:
        """Target minus source value per edge (x_i - x_j for the message j -> i): (B, N, ...) -> (B, E, ...), in at
        least float32, autocast or not.

        Autocast would run the product in bfloat16 / float16, rounding each position (~1 unit after normalisation)
        to ~0.005 before the subtraction: millimetres of error in the distances between nearby nodes (fingers and
        the object at a grasp), larger than the differences the policy must resolve.
        """
        if node_values.dtype in (torch.float16, torch.bfloat16):
            node_values = node_values.float()
        with torch.autocast(node_values.device.type, enabled=False):
            return _incidence_product(self._relative_incidence, node_values)

    def aggregate(self, edge_values: Tensor) -> Tensor:
        """Mean over each node's incoming edges: (B, E, ...) -> (B, N, ...). Nodes with no edge get 0."""
        if self.edge_mask is not None:
            edge_values = edge_values * self.edge_mask.view(self.edge_mask.shape + (1,) * (edge_values.ndim - 3))
        summed = _incidence_product(self._incoming, edge_values)
        return summed * self.inv_degree.view(self.inv_degree.shape + (1,) * (edge_values.ndim - 3))

    def mask_nodes(self, node_values: Tensor) -> Tensor:
        """Zero the masked nodes of (B, N, ...) values (identity without a mask)."""
        if self.node_mask is None:
            return node_values
        return node_values * self.node_mask.view(self.node_mask.shape + (1,) * (node_values.ndim - 2)).to(
            node_values.dtype
        )


def _incidence_product(matrix: Tensor, values: Tensor) -> Tensor:
    """(R, K) matrix times (B, K, ...) values over dim 1 -> (B, R, ...)."""
    flat = values.reshape(values.shape[0], values.shape[1], -1)
    out = torch.matmul(matrix.to(values.dtype), flat)
    return out.view((values.shape[0], matrix.shape[0]) + values.shape[2:])


def masked_mean_pool(node_values: Tensor, node_mask: Tensor | None = None) -> Tensor:
    """Mean over the (unmasked) nodes: (B, N, D) -> (B, D)."""
    if node_mask is None:
        return node_values.mean(dim=1)
    weights = node_mask.to(node_values.dtype).unsqueeze(-1)
    return (node_values * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)
