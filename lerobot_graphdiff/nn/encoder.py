"""Graph encoder with a FiLM generator: observation graph -> per-node embeddings, a graph embedding, and one
(scale, bias) pair per layer of a downstream network, for every graph of the batch separately."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_graphdiff.nn.egnn import MessageGeometry, egcl_stack
from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool


@dataclass
class GraphEncoding:
    """Output of :class:`GraphEncoder`: node embeddings (B, N, D), coordinates (B, N, C, 3), graph embedding (B, D)."""

    nodes: Tensor
    coords: Tensor
    graph: Tensor


@dataclass
class FiLM:
    """Per-graph FiLM parameters for L layers: ``scale`` and ``bias`` of shape (B, L, D)."""

    scale: Tensor
    bias: Tensor

    def layer(self, index: int) -> tuple[Tensor, Tensor]:
        return self.scale[:, index], self.bias[:, index]


def apply_film(h: Tensor, scale: Tensor, bias: Tensor) -> Tensor:
    """Modulate node features h (B, N, D) by one graph's (B, D) scale and bias: h * (1 + scale) + bias."""
    return h * (1.0 + scale.unsqueeze(1)) + bias.unsqueeze(1)


class GraphEncoder(nn.Module):
    """Node-id embedding + node features -> ``num_layers`` EGCL rounds -> masked mean pool -> FiLM generator.

    Args:
        feature_dim: width of the per-node input features.
        hidden_dim: width D of every hidden layer.
        num_layers: number of EGCL rounds.
        num_node_ids / node_id_dim: size of the node-id embedding table and of one embedding.
        num_edge_types / edge_dim: size of the edge-type embedding table and of one embedding.
        num_coord_channels: C, coordinate channels per node.
        film_layers: number of (scale, bias) pairs :meth:`film` generates (0: no FiLM generator).
        film_condition_dim: width of an extra conditioning vector concatenated to the graph embedding
            before the FiLM generator (e.g. a diffusion-step embedding); 0 for none.
        update_coords: whether the EGCL rounds update the coordinates.
        geometry: what every EGCL's messages see (:class:`MessageGeometry`).
    """

    def __init__(
        self,
        feature_dim: int,
        hidden_dim: int,
        num_layers: int,
        num_node_ids: int,
        node_id_dim: int,
        num_edge_types: int,
        edge_dim: int,
        num_coord_channels: int = 1,
        film_layers: int = 0,
        film_condition_dim: int = 0,
        update_coords: bool = True,
        geometry: MessageGeometry = MessageGeometry(),
    ):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.film_layers = film_layers
        self.node_id_embedding = nn.Embedding(num_node_ids, node_id_dim)
        self.edge_type_embedding = nn.Embedding(num_edge_types, edge_dim)
        self.input_mlp = nn.Sequential(
            nn.Linear(feature_dim + node_id_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim)
        )
        self.layers = egcl_stack(
            num_layers,
            hidden_dim,
            edge_dim,
            num_coord_channels,
            update_coords,
            geometry=geometry,
        )
        if film_layers:
            self.film_generator = nn.Sequential(
                nn.SiLU(), nn.Linear(hidden_dim + film_condition_dim, 2 * film_layers * hidden_dim)
            )

    def forward(
        self, features: Tensor, coords: Tensor, node_ids: Tensor, edge_type: Tensor, graph: GraphStructure
    ) -> GraphEncoding:
        """features (B, N, F), coords (B, N, C, 3), node_ids (N,) int64, edge_type (E,) int64."""
        batch = features.shape[0]
        ids = self.node_id_embedding(node_ids).expand(batch, -1, -1)
        h = graph.mask_nodes(self.input_mlp(torch.cat([features, ids], dim=-1)))
        edge_attr = self.edge_type_embedding(edge_type)
        for layer in self.layers:
            h, coords = layer(h, coords, edge_attr, graph)
        return GraphEncoding(nodes=h, coords=coords, graph=masked_mean_pool(h, graph.node_mask))

    def film(self, graph_embedding: Tensor, condition: Tensor | None = None) -> FiLM:
        """FiLM parameters (B, L, D) from each graph's own embedding (and optional (B, ·) condition)."""
        if not self.film_layers:
            raise RuntimeError("this GraphEncoder was built with film_layers=0")
        inputs = graph_embedding if condition is None else torch.cat([graph_embedding, condition], dim=-1)
        params = self.film_generator(inputs).view(inputs.shape[0], self.film_layers, 2, self.hidden_dim)
        return FiLM(scale=params[:, :, 0], bias=params[:, :, 1])
