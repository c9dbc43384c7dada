"""E(n)-equivariant graph convolution (Satorras, Hoogeboom & Welling 2021), batched over a fixed topology.

Node coordinates may have several channels ``(B, N, C, 3)`` (e.g. the node positions at C observation
steps). Messages see every channel's squared distance, and the optional coordinate update moves every
channel along its own relative vectors, so the layer stays equivariant to one E(3) transform applied to
all channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool


def gaussian_rbf(distance: Tensor, num_basis: int, max_distance: float) -> Tensor:
    """(..., C) distances -> (..., C * num_basis) Gaussian radial basis values, centres evenly on [0, max_distance]
    and width = their spacing (SchNet's expansion)."""
    centres = torch.linspace(0.0, max_distance, num_basis, device=distance.device, dtype=distance.dtype)
    width = max_distance / max(num_basis - 1, 1)
    rbf = torch.exp(-(((distance.unsqueeze(-1) - centres) / width) ** 2))
    return rbf.flatten(-2)


@dataclass(frozen=True)
class MessageGeometry:
    """What an :class:`EGCL`'s messages see of the geometry besides the squared distances (validated here once).

    distance_rbf: Gaussian radial-basis functions per distance (0: none); rbf_max_distance: the last centre.
    edge_directions: the relative vectors x_i - x_j themselves. direction_scales: tanh(s * (x_i - x_j)) copies,
    one per scale (needs ``edge_directions``). See :class:`EGCL` for why each exists.
    """

    distance_rbf: int = 0
    rbf_max_distance: float = 3.0
    edge_directions: bool = True
    direction_scales: tuple[float, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "direction_scales", tuple(float(scale) for scale in self.direction_scales))
        if self.distance_rbf < 0 or self.rbf_max_distance <= 0:
            raise ValueError(
                f"distance_rbf must be >= 0 and rbf_max_distance > 0, got {self.distance_rbf} and "
                f"{self.rbf_max_distance}"
            )
        if self.direction_scales and not self.edge_directions:
            raise ValueError(f"direction_scales={self.direction_scales} needs edge_directions=True")
        if any(scale <= 0 for scale in self.direction_scales):
            raise ValueError(f"direction_scales must be positive, got {self.direction_scales}")


class EGCL(nn.Module):
    """One E(n)-equivariant graph convolution layer.

    For a message j -> i with edge attribute a_ij:
        m_ij = phi_e(h_i, h_j, ||x_i - x_j||^2 and RBF(||x_i - x_j||) (per channel), a_ij)
        h_i  <- h_i + phi_h(h_i, mean_j m_ij)                                   (residual)
        x_i  <- x_i + mean_j (x_i - x_j) / (||x_i - x_j|| + 1) * phi_x(m_ij)    (if ``update_coords``)

    ``phi_x`` ends in a bias-free linear layer initialised with gain 0.001 (as in the reference EGNN), and the
    relative vectors are divided by (distance + 1), so coinciding nodes give finite values and gradients.

    ``geometry`` (:class:`MessageGeometry`) chooses what else the messages see. ``distance_rbf`` > 0 adds a
    Gaussian radial-basis expansion of each distance (``rbf_max_distance`` in coordinate units) to the squared
    distance the reference EGNN uses: a few centimetres of difference in a 0.1-1 m distance is a tiny change of
    one input, which the message MLP learns to resolve far more slowly than a shift across basis functions
    (measured: a Lift policy with squared distances only did not react to the cube's position).

    ``edge_directions`` adds the relative vectors x_i - x_j themselves (in the coordinates' frame) to the message
    inputs. The coordinate update stays E(n)-equivariant, but the messages, hence h, are then invariant to
    translations only, not to rotations and reflections. Distances alone cannot tell mirror images apart: a
    robot arm in its (nearly planar) home pose has the same distances to a cube 4 cm to its left as to one
    4 cm to its right, so a distance-only Lift policy did not react to the cube's side at all (measured).
    Gravity and the robot base fix a frame in every task, so direction-aware messages lose no real symmetry.

    ``direction_scales`` (with ``edge_directions``) adds tanh(s * (x_i - x_j)) for every scale s: bounded copies of
    the relative vector that are steep within ~1/s of zero. A grasp needs centimetre precision, i.e. changes of
    ~0.02 position units, which a linear layer fed the raw vector only resolves with large weights. Off by default:
    on Lift (scales 10 and 40, 4000 steps) it measured no gain in success (40 % vs 35-40 %).
    """

    def __init__(
        self,
        hidden_dim: int,
        edge_attr_dim: int,
        num_coord_channels: int = 1,
        update_coords: bool = False,
        eps: float = 1e-8,
        geometry: MessageGeometry = MessageGeometry(),
    ):
        super().__init__()
        self.register_buffer(
            "direction_scales", torch.tensor([1.0, *geometry.direction_scales]).view(-1, 1, 1), persistent=False
        )
        self.num_coord_channels = num_coord_channels
        self.update_coords = update_coords
        self.eps = eps
        self.distance_rbf = geometry.distance_rbf
        self.rbf_max_distance = geometry.rbf_max_distance
        # The first message layer acts on [h_i, h_j, d_ij^2, a_ij]; it is split so that the node terms are
        # computed once per node instead of once per edge (same function, fewer multiplications).
        self.message_target = nn.Linear(hidden_dim, hidden_dim)
        self.message_source = nn.Linear(hidden_dim, hidden_dim, bias=False)
        self.message_distance = nn.Linear(num_coord_channels * (1 + geometry.distance_rbf), hidden_dim, bias=False)
        self.message_edge = nn.Linear(edge_attr_dim, hidden_dim, bias=False)
        direction_dim = 3 * num_coord_channels * (1 + len(geometry.direction_scales))
        self.message_direction = (
            nn.Linear(direction_dim, hidden_dim, bias=False) if geometry.edge_directions else None
        )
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
        relative = graph.relative(x)  # (B, E, C, 3): x_i - x_j
        squared_distance = relative.pow(2).sum(-1)  # (B, E, C)
        # Only the RBF and the coordinate update need the distance itself (the denoiser's layers use neither).
        distance = torch.sqrt(squared_distance + self.eps) if self.distance_rbf or self.update_coords else None
        geometry = squared_distance
        if self.distance_rbf:
            rbf = gaussian_rbf(distance, self.distance_rbf, self.rbf_max_distance)
            geometry = torch.cat([squared_distance, rbf], dim=-1)
        pre = (
            graph.at_targets(self.message_target(h))
            + graph.at_sources(self.message_source(h))
            + self.message_distance(geometry)
            + self.message_edge(edge_attr)
        )
        if self.message_direction is not None:
            pre = pre + self.message_direction(self._direction_features(relative))
        messages = self.message_mlp(pre)  # (B, E, D)
        aggregated = graph.aggregate(messages)
        h = graph.mask_nodes(h + self.node_mlp(torch.cat([h, aggregated], dim=-1)))
        if self.update_coords:
            direction = relative / (distance + 1.0).unsqueeze(-1)
            shift = direction * self.coord_mlp(messages).unsqueeze(-1)  # (B, E, C, 3)
            x = x + graph.mask_nodes(graph.aggregate(shift))
        return h, x

    def _direction_features(self, relative: Tensor) -> Tensor:
        """(B, E, C, 3) relative vectors -> (B, E, S * C * 3): the vector and its tanh(s * vector) copies."""
        if len(self.direction_scales) == 1:  # no scales: the raw vector only (the default, on every layer's path)
            return relative.flatten(-2)
        scaled = relative.unsqueeze(-3) * self.direction_scales  # (B, E, S, C, 3); scale 1 first
        features = torch.cat([scaled[..., :1, :, :], torch.tanh(scaled[..., 1:, :, :])], dim=-3)
        return features.flatten(-3)


def egcl_stack(
    num_layers: int,
    hidden_dim: int,
    edge_attr_dim: int,
    num_coord_channels: int,
    update_coords: bool,
    geometry: MessageGeometry = MessageGeometry(),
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
