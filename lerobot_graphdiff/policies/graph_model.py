"""Network parts every graph policy builds from its config: the topology as buffers with the node <-> action
maps, the observation encoder, and the diffusers noise scheduler."""

from __future__ import annotations

import torch
from diffusers.schedulers.scheduling_ddim import DDIMScheduler
from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
from torch import Tensor, nn

from lerobot_graphdiff.graph.features import OBS_NODE_FEATURES, OBS_NODE_POSITIONS, OBS_NODE_POSITIONS_STANDARDIZED
from lerobot_graphdiff.nn import GraphEncoder, GraphEncoding, GraphStructure
from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig


class GraphTopology(nn.Module):
    """The task graph of ``config.graph_topology`` as (non-persistent) buffers, and the node <-> action maps.

    Buffers: ``edge_index`` (2, E), ``edge_type`` (E,), ``node_ids`` (N,), ``action_index`` (N,) (the action entry
    of each node, 0 for objects), ``action_node_mask`` (N,) bool, ``node_to_action`` (N, A) averaging matrix and
    ``node_weight`` (N,): 1 / (number of nodes carrying the node's entry), 0 for objects, so that a loss
    weighted by it counts every action entry once. A padded topology (``node_mask``, see
    :func:`~lerobot_graphdiff.graph.features.pad_topology`) gives a graph whose padding nodes are masked out.
    """

    def __init__(self, config: GraphPolicyConfig):
        super().__init__()
        topology = config.graph_topology
        action_index = torch.as_tensor(topology["action_index"], dtype=torch.long)
        action_dim = config.action_feature.shape[0]
        self.num_edge_types = len(topology["edge_type_names"])
        self.register_buffer("edge_index", torch.as_tensor(topology["edge_index"], dtype=torch.long), persistent=False)
        self.register_buffer("edge_type", torch.as_tensor(topology["edge_types"], dtype=torch.long), persistent=False)
        self.register_buffer("node_ids", torch.arange(len(action_index)), persistent=False)
        self.register_buffer("action_index", action_index.clamp(min=0), persistent=False)
        self.register_buffer("action_node_mask", action_index >= 0, persistent=False)
        one_hot = torch.zeros(len(action_index), action_dim)
        carriers = torch.nonzero(action_index >= 0).squeeze(-1)
        one_hot[carriers, action_index[carriers]] = 1.0
        carriers_per_entry = one_hot.sum(0).clamp(min=1.0)
        self.register_buffer("node_to_action", one_hot / carriers_per_entry, persistent=False)
        self.register_buffer("node_weight", (one_hot / carriers_per_entry).sum(1), persistent=False)
        node_mask = torch.as_tensor(topology.get("node_mask", [True] * len(action_index)), dtype=torch.bool)
        self.padded = not bool(node_mask.all())
        self.register_buffer("node_mask", node_mask, persistent=False)

    @property
    def num_nodes(self) -> int:
        return len(self.node_ids)

    def graph(self) -> GraphStructure:
        """The graph every sample of a batch shares (padding nodes masked)."""
        return GraphStructure(self.edge_index, self.num_nodes, self.node_mask.unsqueeze(0) if self.padded else None)

    def actions_to_nodes(self, actions: Tensor) -> Tensor:
        """(B, H, A) flat actions -> (B, N, H) per-node trajectories (zero on object nodes)."""
        nodes = actions.index_select(-1, self.action_index).transpose(1, 2)
        return nodes * self.action_node_mask.view(1, -1, 1)

    def nodes_to_actions(self, nodes: Tensor) -> Tensor:
        """(B, N, H) per-node trajectories -> (B, H, A), averaging nodes that share an entry; in ``nodes``' dtype,
        also under autocast (a float32 reverse chain gives float32 actions)."""
        with torch.autocast(nodes.device.type, enabled=False):
            return torch.einsum("bnh,na->bha", nodes, self.node_to_action.to(nodes.dtype))


class ObservationEncoder(nn.Module):
    """EGNN encoding of the observation graph over ``n_obs_steps``: node features (and, with
    ``standardized_positions``, standardised positions) of every step as node inputs, the positions of every
    step as coordinate channels."""

    def __init__(self, config: GraphPolicyConfig, num_edge_types: int):
        super().__init__()
        self.observation_keys = (OBS_NODE_FEATURES, OBS_NODE_POSITIONS) + (
            (OBS_NODE_POSITIONS_STANDARDIZED,) if config.standardized_positions else ()
        )
        self.encoder = GraphEncoder(
            feature_dim=config.n_obs_steps * (config.node_feature_dim + 3 * config.standardized_positions),
            hidden_dim=config.hidden_dim,
            num_layers=config.encoder_layers,
            num_node_ids=config.max_node_ids,
            node_id_dim=config.node_id_embed_dim,
            num_edge_types=num_edge_types,
            edge_dim=config.edge_type_embed_dim,
            num_coord_channels=config.n_obs_steps,
            update_coords=config.encoder_update_coords,
            geometry=config.message_geometry(),
        )

    def forward(self, observation: dict[str, Tensor], topology: GraphTopology, graph: GraphStructure) -> GraphEncoding:
        """observation: node features (B, T, N, F) and positions (B, T, N, 3) (+ standardised positions), processed."""
        features, positions = observation[OBS_NODE_FEATURES], observation[OBS_NODE_POSITIONS]
        if OBS_NODE_POSITIONS_STANDARDIZED in self.observation_keys:
            if OBS_NODE_POSITIONS_STANDARDIZED not in observation:
                raise KeyError(
                    f"standardized_positions=True needs {OBS_NODE_POSITIONS_STANDARDIZED!r} in the batch: run the "
                    "policy's preprocessor built with the dataset statistics"
                )
            features = torch.cat([features, observation[OBS_NODE_POSITIONS_STANDARDIZED]], dim=-1)
        b, t, n, f = features.shape
        features = features.permute(0, 2, 1, 3).reshape(b, n, t * f)
        coords = positions.permute(0, 2, 1, 3)  # (B, N, T, 3): one coordinate channel per observation step
        return self.encoder(features, coords, topology.node_ids, topology.edge_type, graph)


def make_noise_scheduler(config: GraphPolicyConfig) -> DDPMScheduler | DDIMScheduler:
    """The diffusers scheduler named by ``config.noise_scheduler_type`` with the config's schedule."""
    cls = DDPMScheduler if config.noise_scheduler_type == "DDPM" else DDIMScheduler
    ends = {k: getattr(config, k) for k in ("beta_start", "beta_end") if getattr(config, k) is not None}
    return cls(
        num_train_timesteps=config.num_train_timesteps,
        **ends,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        clip_sample_range=config.clip_sample_range,
        prediction_type=config.prediction_type,
    )
