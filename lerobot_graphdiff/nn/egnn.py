"""E(n)-equivariant graph convolution (Satorras, Hoogeboom & Welling 2021), batched over a fixed topology.

Node coordinates may have several channels ``(B, N, C, 3)`` (e.g. the node positions at C observation
steps). Messages see every channel's squared distance, and the optional coordinate update moves every
channel along its own relative vectors, so the layer is equivariant to one E(3) transform applied to all
channels; with ``MessageGeometry.edge_directions`` (the default) to translations only (see :class:`EGCL`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool


@dataclass(frozen=True)
class MessageGeometry:
    """What an :class:`EGCL`'s messages see of the geometry besides the squared distances.

    edge_directions: the relative vectors x_i - x_j themselves (see :class:`EGCL` for why).
    """

    edge_directions: bool = True


DEFAULT_GEOMETRY = MessageGeometry()


class EGCL(nn.Module):
    """One E(n)-equivariant graph convolution layer.

    For a message j -> i with edge attribute a_ij:
        m_ij = phi_e(h_i, h_j, ||x_i - x_j||^2 (per channel), x_i - x_j (with edge_directions), a_ij)
        h_i  <- h_i + phi_h(h_i, mean_j m_ij)                                   (residual)
        x_i  <- x_i + mean_j (x_i - x_j) / (||x_i - x_j|| + 1) * phi_x(m_ij)    (if ``update_coords``)

    ``phi_x`` ends in a bias-free linear layer initialised with gain 0.001 (as in the reference EGNN), and the
    relative vectors are divided by (distance + 1), so coinciding nodes give finite values and gradients.

    ``geometry`` (:class:`MessageGeometry`) chooses what else the messages see. ``edge_directions`` adds the
    relative vectors x_i - x_j themselves (in the coordinates' frame) to the message inputs. The messages, hence h,
    are then invariant to translations only, not to rotations and reflections, and so is the coordinate update's
    factor phi_x(m_ij): the layer is translation-equivariant only. Distances alone cannot tell mirror images apart:
    a robot arm in its (nearly planar) home pose has the same distances to a cube 4 cm to its left as to one
    4 cm to its right, so a distance-only Lift policy did not react to the cube's side at all (measured).
    Gravity and the robot base fix a frame in every task, so direction-aware messages lose no real symmetry.
    (Radial-basis expansions of the distances and tanh-scaled direction copies were measured and dropped: no
    gain on Lift, docs/results.md.)
    """

    def __init__(
        self,
        hidden_dim: int,
        edge_attr_dim: int,
        num_coord_channels: int = 1,
        update_coords: bool = False,
        eps: float = 1e-8,
        geometry: MessageGeometry = DEFAULT_GEOMETRY,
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
        self.message_direction = (
            nn.Linear(3 * num_coord_channels, hidden_dim, bias=False) if geometry.edge_directions else None
        )
        self.message_mlp = nn.Sequential(nn.SiLU(), nn.Linear(hidden_dim, hidden_dim), nn.SiLU())
        self.node_mlp = nn.Sequential(
            nn.Linear(2 * hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim)
        )
        if update_coords:
            last = nn.Linear(hidden_dim, num_coord_channels, bias=False)
            nn.init.xavier_uniform_(last.weight, gain=0.001)
            self.coord_mlp = nn.Sequential(nn.Linear(hidden_dim, hidden_dim), nn.SiLU(), last)

    def forward(
        self, h: Tensor, x: Tensor, edge_attr: Tensor, graph: GraphStructure, copies: int = 1
    ) -> tuple[Tensor, Tensor]:
        """h (B * copies, N, D) invariant features, x (B, N, C, 3) coordinates, edge_attr (E, De) or
        (B * copies, E, De).

        Each run of ``copies`` consecutive graphs of ``h`` shares one graph's coordinates (ARGG's generation steps of
        one sample differ in their features only), so the geometric message terms are computed once per run.
        Returns the updated (h, x); x is returned unchanged when ``update_coords`` is False.
        """
        if x.shape[-2] != self.num_coord_channels:
            raise ValueError(
                f"EGCL built for {self.num_coord_channels} coordinate channels, got x of shape {tuple(x.shape)}"
            )
        if h.shape[0] != x.shape[0] * copies:
            raise ValueError(f"h holds {h.shape[0]} graphs, x {x.shape[0]} x {copies} copies")
        if copies > 1 and self.update_coords:
            raise ValueError("copies share their coordinates, so the layer cannot update them")
        relative = graph.relative(x)  # (B, E, C, 3): x_i - x_j
        squared_distance = relative.pow(2).sum(-1)  # (B, E, C)
        geometric = self.message_distance(squared_distance)
        if self.message_direction is not None:
            geometric = geometric + self.message_direction(relative.flatten(-2))
        pre = (
            graph.at_targets(self.message_target(h))
            + graph.at_sources(self.message_source(h))
            + self.message_edge(edge_attr)
        )
        pre = (pre.unflatten(0, (-1, copies)) + geometric.unsqueeze(1)).flatten(0, 1)
        messages = self.message_mlp(pre)  # (B * copies, E, D)
        aggregated = graph.aggregate(messages)
        h = graph.mask_nodes(h + self.node_mlp(torch.cat([h, aggregated], dim=-1)))
        if self.update_coords:
            distance = torch.sqrt(squared_distance + self.eps)
            direction = relative / (distance + 1.0).unsqueeze(-1)
            shift = direction * self.coord_mlp(messages).unsqueeze(-1)  # (B, E, C, 3)
            x = x + graph.mask_nodes(graph.aggregate(shift))
        return h, x


def egcl_stack(
    num_layers: int,
    hidden_dim: int,
    edge_attr_dim: int,
    num_coord_channels: int,
    update_coords: bool,
    geometry: MessageGeometry = DEFAULT_GEOMETRY,
) -> nn.ModuleList:
    """``num_layers`` identically configured :class:`EGCL` rounds."""
    return nn.ModuleList(
        EGCL(hidden_dim, edge_attr_dim, num_coord_channels, update_coords=update_coords, geometry=geometry)
        for _ in range(num_layers)
    )


class GlobalContext(nn.Module):
    """Virtual-node exchange: h_i <- h_i + phi(mean_k h_k). Invariant, and lets far-apart nodes agree within one
    layer (e.g. on which mode of a multimodal action distribution the whole robot follows)."""

    def __init__(self, hidden_dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim))

    def forward(self, h: Tensor, graph: GraphStructure) -> Tensor:
        return graph.mask_nodes(h + self.mlp(masked_mean_pool(h, graph.node_mask)).unsqueeze(1))
