"""GraphDDPM policy: DDPM noise prediction over the joint nodes of the scene graph.

The observation graph (node features and positions over ``n_obs_steps``) is encoded once per chunk by an
EGNN :class:`~lerobot_graphdiff.nn.GraphEncoder`; the noise predictor is an EGNN over the same graph whose
node features are the noisy per-node action trajectories, modulated before every layer by FiLM parameters
generated per graph from the graph embedding and the diffusion-step embedding.
"""

from __future__ import annotations

import copy
from collections import deque

import torch
from diffusers.schedulers.scheduling_ddim import DDIMScheduler
from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from torch import Tensor, nn

from lerobot_graphdiff.graph.features import (
    ACTION,
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_NODE_POSITIONS_STANDARDIZED,
    read_topology,
)
from lerobot_graphdiff.nn import (
    DiffusionStepEncoder,
    FiLM,
    GlobalContext,
    GraphEncoder,
    GraphEncoding,
    GraphStructure,
    MessageGeometry,
    apply_film,
    egcl_stack,
)
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

ACTION_IS_PAD = "action_is_pad"


class GraphNoisePredictor(nn.Module):
    """EGNN predicting each node's noise (or clean trajectory) (B, N, H) from its noisy trajectory.

    Each layer: FiLM (per graph) -> global context exchange (virtual node) -> EGCL. Without the global
    exchange, nodes more than L hops apart cannot agree on one action mode (measured: the multimodality
    toy gave incoherent per-joint modes in ~45 % of the samples).
    """

    def __init__(
        self,
        horizon: int,
        hidden_dim: int,
        num_layers: int,
        num_edge_types: int,
        edge_dim: int,
        num_coord_channels: int,
        geometry: MessageGeometry = MessageGeometry(),
    ):
        super().__init__()
        # Node input: the noisy trajectory and the encoder's embedding of that node.
        self.input_mlp = nn.Sequential(
            nn.Linear(horizon + hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim)
        )
        self.edge_type_embedding = nn.Embedding(num_edge_types, edge_dim)
        self.layers = egcl_stack(
            num_layers,
            hidden_dim,
            edge_dim,
            num_coord_channels,
            False,
            geometry=geometry,
        )
        self.global_context = nn.ModuleList(GlobalContext(hidden_dim) for _ in range(num_layers))
        self.head = nn.Sequential(nn.Linear(hidden_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, horizon))

    def forward(
        self, noisy: Tensor, encoding: GraphEncoding, film: FiLM, edge_type: Tensor, graph: GraphStructure
    ) -> Tensor:
        h = self.input_mlp(torch.cat([noisy, encoding.nodes], dim=-1))
        edge_attr = self.edge_type_embedding(edge_type)
        for index, (layer, context) in enumerate(zip(self.layers, self.global_context, strict=True)):
            h = apply_film(h, *film.layer(index))
            h, _ = layer(context(h, graph), encoding.coords, edge_attr, graph)
        return self.head(h)


class GraphDDPMNetwork(nn.Module):
    """Encoder + step encoder + noise predictor, with the topology as (non-persistent) buffers."""

    def __init__(self, config: GraphDDPMConfig):
        super().__init__()
        topology = config.graph_topology
        num_edge_types = len(topology["edge_type_names"])
        action_index = torch.as_tensor(topology["action_index"], dtype=torch.long)
        action_dim = config.action_feature.shape[0]
        self.register_buffer("edge_index", torch.as_tensor(topology["edge_index"], dtype=torch.long), persistent=False)
        self.register_buffer("edge_type", torch.as_tensor(topology["edge_types"], dtype=torch.long), persistent=False)
        self.register_buffer("node_ids", torch.arange(len(action_index)), persistent=False)
        self.register_buffer("action_index", action_index.clamp(min=0), persistent=False)
        self.register_buffer("action_node_mask", action_index >= 0, persistent=False)
        # (N, A) averaging matrix: action entry a = mean of the nodes that carry it (the two fingers -> gripper).
        one_hot = torch.zeros(len(action_index), action_dim)
        carriers = torch.nonzero(action_index >= 0).squeeze(-1)
        one_hot[carriers, action_index[carriers]] = 1.0
        self.register_buffer("node_to_action", one_hot / one_hot.sum(0).clamp(min=1.0), persistent=False)

        hidden = config.hidden_dim
        geometry = config.message_geometry()
        self.encoder = GraphEncoder(
            feature_dim=config.n_obs_steps * (config.node_feature_dim + 3 * config.standardized_positions),
            hidden_dim=hidden,
            num_layers=config.encoder_layers,
            num_node_ids=config.max_node_ids,
            node_id_dim=config.node_id_embed_dim,
            num_edge_types=num_edge_types,
            edge_dim=config.edge_type_embed_dim,
            num_coord_channels=config.n_obs_steps,
            film_layers=config.denoiser_layers,
            film_condition_dim=hidden,
            update_coords=config.encoder_update_coords,
            geometry=geometry,
        )
        self.step_encoder = DiffusionStepEncoder(hidden)
        self.noise_predictor = GraphNoisePredictor(
            config.horizon,
            hidden,
            config.denoiser_layers,
            num_edge_types,
            config.edge_type_embed_dim,
            config.n_obs_steps,
            geometry=geometry,
        )

        self.observation_keys = (OBS_NODE_FEATURES, OBS_NODE_POSITIONS) + (
            (OBS_NODE_POSITIONS_STANDARDIZED,) if config.standardized_positions else ()
        )

    def graph(self) -> GraphStructure:
        return GraphStructure(self.edge_index, len(self.node_ids))

    def encode(self, batch: dict[str, Tensor], graph: GraphStructure) -> GraphEncoding:
        """batch: node features (B, T, N, F) and positions (B, T, N, 3) (+ standardised positions), processed."""
        features, positions = batch[OBS_NODE_FEATURES], batch[OBS_NODE_POSITIONS]
        if OBS_NODE_POSITIONS_STANDARDIZED in self.observation_keys:
            if OBS_NODE_POSITIONS_STANDARDIZED not in batch:
                raise KeyError(
                    f"standardized_positions=True needs {OBS_NODE_POSITIONS_STANDARDIZED!r} in the batch: run the "
                    "policy's preprocessor built with the dataset statistics"
                )
            features = torch.cat([features, batch[OBS_NODE_POSITIONS_STANDARDIZED]], dim=-1)
        b, t, n, f = features.shape
        features = features.permute(0, 2, 1, 3).reshape(b, n, t * f)
        coords = positions.permute(0, 2, 1, 3)  # (B, N, T, 3): one coordinate channel per observation step
        return self.encoder(features, coords, self.node_ids, self.edge_type, graph)

    def predict(self, noisy: Tensor, timesteps: Tensor, encoding: GraphEncoding, graph: GraphStructure) -> Tensor:
        """Noise (or sample) prediction (B, N, H); only action-carrying nodes see a trajectory."""
        noisy = noisy * self.action_node_mask.view(1, -1, 1)
        film = self.encoder.film(encoding.graph, self.step_encoder(timesteps))
        return self.noise_predictor(noisy, encoding, film, self.edge_type, graph)

    def actions_to_nodes(self, actions: Tensor) -> Tensor:
        """(B, H, A) flat actions -> (B, N, H) per-node trajectories (zero on object nodes)."""
        nodes = actions.index_select(-1, self.action_index).transpose(1, 2)
        return nodes * self.action_node_mask.view(1, -1, 1)

    def nodes_to_actions(self, nodes: Tensor) -> Tensor:
        """(B, N, H) per-node trajectories -> (B, H, A), averaging nodes that share an entry."""
        return torch.einsum("bnh,na->bha", nodes, self.node_to_action)


def make_noise_scheduler(config: GraphDDPMConfig) -> DDPMScheduler | DDIMScheduler:
    cls = DDPMScheduler if config.noise_scheduler_type == "DDPM" else DDIMScheduler
    return cls(
        num_train_timesteps=config.num_train_timesteps,
        beta_start=config.beta_start,
        beta_end=config.beta_end,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        clip_sample_range=config.clip_sample_range,
        prediction_type=config.prediction_type,
    )


class GraphDDPMPolicy(PreTrainedPolicy):
    """GraphDDPM as a LeRobot policy (expects batches already normalised by its preprocessor)."""

    config_class = GraphDDPMConfig
    name = "graphddpm"

    def __init__(self, config: GraphDDPMConfig, dataset_meta=None, **kwargs):
        super().__init__(config)
        if config.graph_topology is None:
            if dataset_meta is None:
                raise ValueError(
                    "GraphDDPMConfig.graph_topology is empty and no dataset_meta was given: build the policy from "
                    "a dataset converted by graphdiff-convert (make_policy passes its metadata) or set graph_topology"
                )
            config.graph_topology = read_topology(dataset_meta.root)
        config.validate_features()
        self.config = config
        self.model = GraphDDPMNetwork(config)
        self.ema_model = copy.deepcopy(self.model).requires_grad_(False) if config.use_ema else None
        self.register_buffer("ema_steps", torch.zeros((), dtype=torch.long))
        self.noise_scheduler = make_noise_scheduler(config)
        self.num_inference_steps = config.num_inference_steps or config.num_train_timesteps
        self.reset()

    # --- LeRobot policy API -------------------------------------------------------------------------------
    def get_optim_params(self):
        return self.model.parameters()

    def reset(self):
        """Clear the observation, action and executed-action queues (call on env reset)."""
        self._queues = {key: deque(maxlen=self.config.n_obs_steps) for key in self.model.observation_keys}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)
        self._executed = deque(maxlen=max(self.config.n_obs_steps - 1, 1))

    @torch.no_grad()
    def update(self):
        """EMA step, called by lerobot-train after each optimizer step (decay warms up as (1+n)/(10+n))."""
        if self.ema_model is None:
            return
        self.ema_steps += 1
        n = float(self.ema_steps)
        decay = min(self.config.ema_decay, (1.0 + n) / (10.0 + n))
        ema, live = list(self.ema_model.parameters()), list(self.model.parameters())
        torch._foreach_lerp_(ema, live, 1.0 - decay)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """DDPM loss on the action-carrying nodes, padded and inpainted steps left out."""
        model = self.model
        graph = model.graph()
        actions, is_pad = batch[ACTION], batch[ACTION_IS_PAD]
        if actions.shape[1] != self.config.horizon:
            raise ValueError(
                f"batch[{ACTION!r}] has {actions.shape[1]} steps, the config's horizon is {self.config.horizon}"
            )
        clean = model.actions_to_nodes(actions)
        noise = torch.randn_like(clean)
        timesteps = torch.randint(0, self.config.num_train_timesteps, (clean.shape[0],), device=clean.device)
        noisy = self.noise_scheduler.add_noise(clean, noise, timesteps)
        known = self.known_steps(is_pad)
        if known is not None:
            noisy = torch.where(known.unsqueeze(1), clean, noisy)
        prediction = model.predict(noisy, timesteps, model.encode(batch, graph), graph)
        target = noise if self.config.prediction_type == "epsilon" else clean
        mask = model.action_node_mask.view(1, -1, 1) & ~is_pad.unsqueeze(1)
        if known is not None:
            mask = mask & ~known.unsqueeze(1)
        mask = mask.to(prediction.dtype).expand_as(prediction)
        squared_error = (prediction - target).pow(2) * mask
        per_sample = squared_error.flatten(1).sum(1) / mask.flatten(1).sum(1).clamp(min=1.0)
        if reduction == "none":
            return per_sample, {}
        loss = squared_error.sum() / mask.sum().clamp(min=1.0)
        return loss, {}

    def known_steps(self, is_pad: Tensor) -> Tensor | None:
        """(B, H) bool: the window's past (already executed, not padded) steps, clamped when inpainting."""
        if not self.config.inpaint_last_action:
            return None
        past = torch.arange(is_pad.shape[1], device=is_pad.device) < self.config.n_obs_steps - 1
        return past.unsqueeze(0) & ~is_pad

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """(B, n_action_steps, A) normalised actions from the current step.

        Online (after ``select_action`` filled the queues) the observation history comes from the queues;
        offline the batch must hold (B, n_obs_steps, ...) observations (and, for inpainting, the window's
        ``action`` / ``action_is_pad``). ``noise`` (B, N, horizon) replaces the initial Gaussian sample.
        """
        online = len(self._queues[OBS_NODE_FEATURES]) > 0
        if online:
            observation = {k: torch.stack(list(self._queues[k]), dim=1) for k in self.model.observation_keys}
            known_actions, known = self._executed_window(observation[OBS_NODE_FEATURES])
        else:
            observation = {k: batch[k] for k in self.model.observation_keys if k in batch}
            if observation[OBS_NODE_FEATURES].ndim == 3 and self.config.n_obs_steps == 1:
                observation = {k: v.unsqueeze(1) for k, v in observation.items()}
            known_actions, known = None, None
            if self.config.inpaint_last_action and ACTION in batch:
                known_actions, known = batch[ACTION], self.known_steps(batch[ACTION_IS_PAD])
        if observation[OBS_NODE_FEATURES].shape[1] != self.config.n_obs_steps:
            raise ValueError(
                f"expected {self.config.n_obs_steps} observation steps, got {observation[OBS_NODE_FEATURES].shape[1]}"
            )
        actions = self.sample(observation, noise=noise, known_actions=known_actions, known=known)
        start = self.config.n_obs_steps - 1
        return actions[:, start : start + self.config.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One (B, A) normalised action; a new chunk is generated every ``n_action_steps`` calls."""
        self._queues = populate_queues(self._queues, {k: batch[k] for k in self.model.observation_keys})
        if len(self._queues[ACTION]) == 0:
            self._queues[ACTION].extend(self.predict_action_chunk(batch, noise=noise).transpose(0, 1))
        action = self._queues[ACTION].popleft()
        self._executed.append(action)
        return action

    # --- sampling ----------------------------------------------------------------------------------------
    def _executed_window(self, like: Tensor) -> tuple[Tensor | None, Tensor | None]:
        """The executed actions placed at the window's past steps, and which steps they fill."""
        if not self.config.inpaint_last_action or not self._executed:
            return None, None
        b, horizon, past = like.shape[0], self.config.horizon, self.config.n_obs_steps - 1
        actions = torch.zeros(b, horizon, self.config.action_feature.shape[0], device=like.device, dtype=like.dtype)
        known = torch.zeros(b, horizon, dtype=torch.bool, device=like.device)
        executed = list(self._executed)
        for offset, action in enumerate(executed):  # at most n_obs_steps - 1 steps
            step = past - len(executed) + offset
            actions[:, step] = action
            known[:, step] = True
        return actions, known

    def sample(
        self,
        observation: dict[str, Tensor],
        noise: Tensor | None = None,
        known_actions: Tensor | None = None,
        known: Tensor | None = None,
    ) -> Tensor:
        """Run the reverse chain; returns the whole (B, horizon, A) normalised window."""
        model = self.ema_model if (self.ema_model is not None and not self.training) else self.model
        graph = model.graph()
        encoding = model.encode(observation, graph)
        b = encoding.nodes.shape[0]
        sample = (
            noise
            if noise is not None
            else torch.randn(
                b, len(model.node_ids), self.config.horizon, device=encoding.nodes.device, dtype=encoding.nodes.dtype
            )
        )
        clamp = None
        if known is not None:
            clamp = (known.unsqueeze(1), model.actions_to_nodes(known_actions))
        self.noise_scheduler.set_timesteps(self.num_inference_steps)
        for t in self.noise_scheduler.timesteps:
            if clamp is not None:
                sample = torch.where(clamp[0], clamp[1], sample)
            timesteps = t.expand(b).to(sample.device)
            prediction = model.predict(sample, timesteps, encoding, graph)
            sample = self.noise_scheduler.step(prediction, t, sample).prev_sample
        if clamp is not None:
            sample = torch.where(clamp[0], clamp[1], sample)
        return model.nodes_to_actions(sample)
