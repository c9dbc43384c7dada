"""E(n)-equivariant graph convolution (Satorras, Hoogeboom & Welling 2021), batched over a fixed topology.

Node coordinates may have several channels ``(B, N, C, 3)`` (e.g. the node positions at C observation
steps). Messages see every channel's squared distance, and the optional coordinate update moves every
channel along its own relative vectors, so the layer stays equivariant to one E(3) transform applied to
all channels.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool


class EGCL(nn.Module):
    """One E(n)-equivariant graph convolution layer.

    For a message j -> i with edge attribute a_ij:
        m_ij = phi_e(h_i, h_j, ||x_i - x_j||^2 (per channel), a_ij)
        h_i  <- h_i + phi_h(h_i, mean_j m_ij)                                   (residual)
        x_i  <- x_i + mean_j (x_i - x_j) / (||x_i - x_j|| + 1) * phi_x(m_ij)    (if ``update_coords``)

    ``phi_x`` ends in a bias-free linear layer initialised with gain 0.001 (as in the reference EGNN), and the
    relative vectors are divided by (distance + 1), so coinciding nodes give finite values and gradients.
    """

    def __init__(
        self,
        hidden_dim: int,
        edge_attr_dim: int,
        num_coord_channels: int = 1,
        update_coords: bool = False,
        eps: float = 1e-8,
    ):
        super().__init__()
        self.num_coord_channels = num_coord_channels
        self.update_coords = update_coords
        self.eps = eps
        # The first message layer acts on [h_i, h_j, d_ij^2, a_ij]; it is split so that the node terms are
        # computed once per node instead of once per edge (same function, fewer multiplications).
        self.message_target = nn.Linear(hidden_dim, hidden_dim)
        self.message_source = nn.Linear(hidden_dim, hidden_dim, bias=False)
        self.message_distance = nn.Linear(num_coord_channels, hidden_dim, bias=False)
        self.message_edge = nn.Linear(edge_attr_dim, hidden_dim, bias=False)
        self.message_mlp = nn.Sequential(nn.SiLU(), nn.Linear(hidden_dim, hidden_dim), nn.SiLU())
        self.node_mlp = nn.Sequential(
            nn.Linear(2 * hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim)
        )
        if update_coords:
            last = nn.Linear(hidden_dim, num_coord_channels, bias=False)
            nn.init.xavier_uniform_(last.weight, gain=0.001)
            self.coord_mlp = nn.Sequential(nn.Linear(hidden_dim, hidden_dim), nn.SiLU(), last)

    def forward(self, h: Tensor, x: Tensor, edge_attr: Tensor, graph: GraphStructure) -> tuple[Tensor, Tensor]:
        """h (B, N, D) invariant features, x (B, N, C, 3) coordinates, edge_attr (E, De) or (B, E, De).

        Returns the updated (h, x); x is returned unchanged when ``update_coords`` is False.
        """
        if x.shape[-2] != self.num_coord_channels:
            raise ValueError(
                f"EGCL built for {self.num_coord_channels} coordinate channels, got x of shape {tuple(x.shape)}"
            )
        source, target = graph.source, graph.target
        relative = x[:, target] - x[:, source]  # (B, E, C, 3): x_i - x_j
        squared_distance = relative.pow(2).sum(-1)  # (B, E, C)
        pre = (
            self.message_target(h)[:, target]
            + self.message_source(h)[:, source]
            + self.message_distance(squared_distance)
            + self.message_edge(edge_attr)
        )
        messages = self.message_mlp(pre)  # (B, E, D)
        aggregated = graph.aggregate(messages)
        h = graph.mask_nodes(h + self.node_mlp(torch.cat([h, aggregated], dim=-1)))
        if self.update_coords:
            distance = torch.sqrt(squared_distance + self.eps)
            direction = relative / (distance + 1.0).unsqueeze(-1)
            shift = direction * self.coord_mlp(messages).unsqueeze(-1)  # (B, E, C, 3)
            x = x + graph.mask_nodes(graph.aggregate(shift))
        return h, x


class GlobalContext(nn.Module):
    """Virtual-node exchange: h_i <- h_i + phi(mean_k h_k). Invariant, and lets far-apart nodes agree within one
    layer (e.g. on which mode of a multimodal action distribution the whole robot follows)."""

    def __init__(self, hidden_dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim))

    def forward(self, h: Tensor, graph: GraphStructure) -> Tensor:
        return graph.mask_nodes(h + self.mlp(masked_mean_pool(h, graph.node_mask)).unsqueeze(1))
