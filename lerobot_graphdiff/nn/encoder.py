"""Graph encoder: observation graph -> per-node embeddings, updated coordinates and a graph embedding
(the input of a :class:`~lerobot_graphdiff.nn.film.FiLMGenerator`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_graphdiff.nn.egnn import DEFAULT_GEOMETRY, MessageGeometry, egcl_stack
from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool


@dataclass
class GraphEncoding:
    """Output of :class:`GraphEncoder`: node embeddings (B, N, D), coordinates (B, N, C, 3), graph embedding (B, D)."""

    nodes: Tensor
    coords: Tensor
    graph: Tensor


class GraphEncoder(nn.Module):
    """Node-id embedding + node features -> ``num_layers`` EGCL rounds -> masked mean pool.

    Args:
        feature_dim: width of the per-node input features.
        hidden_dim: width D of every hidden layer.
        num_layers: number of EGCL rounds.
        num_node_ids / node_id_dim: size of the node-id embedding table and of one embedding.
        num_edge_types / edge_dim: size of the edge-type embedding table and of one embedding.
        num_coord_channels: C, coordinate channels per node.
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
        update_coords: bool = True,
        geometry: MessageGeometry = DEFAULT_GEOMETRY,
    ):
        super().__init__()
        self.hidden_dim = hidden_dim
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
