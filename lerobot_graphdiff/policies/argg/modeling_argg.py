"""ARGG policy: the action graph generated one robot node per step (or one per robot) by an EGNN, conditioned on
the observation graph.

Step k of the generation (k = 0 ... K-1 over the K action-carrying nodes in ``node_order``, or over the K nodes per
robot with ``parallel_robots``) runs the generator EGNN on the scene graph in which every node has a *role*: object,
generated (its trajectory is known: generated at an earlier step, or the ground truth in teacher forcing), query
(the node(s) of step k; only their already executed steps are known, with inpainting) or pending (generated later:
no trajectory). Every node sits at its observed position and carries its observation encoding, so masking a node
hides its action, never its geometry. The head turns each query node's embedding (with the graph's mean embedding)
into its H-step trajectory.

Training runs all K steps of every sample as one batch of B x K graphs (teacher forcing); sampling runs exactly K
generator passes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_graphdiff.graph.features import ACTION
from lerobot_graphdiff.nn import (
    DiffusionStepEncoder,
    FiLM,
    FiLMGenerator,
    GlobalContext,
    GraphEncoding,
    GraphStructure,
    apply_film,
    egcl_stack,
    masked_mean_pool,
)
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graph_model import GraphTopology, ObservationEncoder
from lerobot_graphdiff.policies.graph_policy import GraphPolicy, weighted_mse

ROLE_OBJECT, ROLE_GENERATED, ROLE_QUERY, ROLE_PENDING = range(4)


def _mlp(in_dim: int, hidden_dim: int, out_dim: int, hidden_layers: int = 1) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(in_dim, hidden_dim), nn.SiLU()]
    for _ in range(hidden_layers - 1):
        layers += [nn.Linear(hidden_dim, hidden_dim), nn.SiLU()]
    return nn.Sequential(*layers, nn.Linear(hidden_dim, out_dim))


class NodeGenerator(nn.Module):
    """EGNN over step graphs: node inputs (trajectory values, which of them are visible, observation encoding,
    role) -> ``num_layers`` x (FiLM -> global context -> EGCL) -> per-node embeddings (G, N, width)."""

    def __init__(self, config: ARGGConfig, num_edge_types: int):
        super().__init__()
        width, horizon = config.generator_width, config.horizon
        self.input_mlp = _mlp(2 * horizon + config.hidden_dim, width, width)
        self.role_embedding = nn.Embedding(4, width)
        self.edge_type_embedding = nn.Embedding(num_edge_types, config.edge_type_embed_dim)
        self.layers = egcl_stack(
            config.generator_layers,
            width,
            config.edge_type_embed_dim,
            config.n_obs_steps,
            False,
            geometry=config.message_geometry(),
        )
        self.global_context = nn.ModuleList(GlobalContext(width) for _ in range(config.generator_layers))

    def forward(
        self,
        values: Tensor,
        visible: Tensor,
        roles: Tensor,
        nodes: Tensor,
        coords: Tensor,
        film: FiLM,
        edge_type: Tensor,
        graph: GraphStructure,
    ) -> Tensor:
        """G = B x S step graphs, S consecutive ones per sample: values / visible (G, N, H), roles (G, N) and FiLM
        of the G graphs; the B samples' node encodings (B, N, D) and coordinates (B, N, C, 3)."""
        copies = values.shape[0] // coords.shape[0]
        # The input MLP's first layer on [values * visible, visible, nodes], with the encoding's term computed
        # once per sample rather than once per step graph.
        first = self.input_mlp[0]
        split = 2 * values.shape[-1]
        trajectory = torch.cat([values * visible, visible.to(values.dtype)], dim=-1)
        pre = F.linear(trajectory, first.weight[:, :split], first.bias).unflatten(0, (-1, copies))
        pre = pre + F.linear(nodes, first.weight[:, split:]).unsqueeze(1)
        h = self.input_mlp[1:](pre.flatten(0, 1)) + self.role_embedding(roles)
        edge_attr = self.edge_type_embedding(edge_type)
        for index, (layer, context) in enumerate(zip(self.layers, self.global_context, strict=True)):
            h = apply_film(h, *film.layer(index))
            h, _ = layer(context(h, graph), coords, edge_attr, graph, copies=copies)
        return h


class _ModulatedBlock(nn.Module):
    """Residual MLP block whose normalised input is scaled, shifted and gated by a condition (adaLN)."""

    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 3 * width))
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, h: Tensor, condition: Tensor) -> Tensor:
        shift, scale, gate = self.modulation(condition).chunk(3, dim=-1)
        return h + gate * self.mlp(self.norm(h) * (1.0 + scale) + shift)


class DenoisingHead(nn.Module):
    """Per-node denoiser: (noisy H-step trajectory, diffusion step, node readout) -> noise (or clean) prediction.

    A residual MLP whose blocks are modulated by the step embedding plus the projected readout (as MAR's
    per-token diffusion head): a plain MLP on the concatenated inputs, at the same width, left ~20 % of the
    samples of the two-mode toy between the modes after 1200 steps.
    """

    def __init__(self, horizon: int, readout_dim: int, hidden_dim: int, num_blocks: int):
        super().__init__()
        self.step_encoder = DiffusionStepEncoder(hidden_dim)
        self.condition = nn.Linear(readout_dim, hidden_dim)
        self.input = nn.Linear(horizon, hidden_dim)
        self.blocks = nn.ModuleList(_ModulatedBlock(hidden_dim) for _ in range(num_blocks))
        self.output = nn.Sequential(nn.LayerNorm(hidden_dim), nn.Linear(hidden_dim, horizon))

    def forward(self, noisy: Tensor, timesteps: Tensor, readout: Tensor) -> Tensor:
        return self.denoise(noisy, self.step_encoder(timesteps) + self.condition(readout))

    def denoise(self, noisy: Tensor, condition: Tensor) -> Tensor:
        """The prediction for a precomputed condition = step embedding + projected readout (both (·, width))."""
        h = self.input(noisy)
        for block in self.blocks:
            h = block(h, condition)
        return self.output(h)


class ARGGNetwork(nn.Module):
    """Observation encoder -> FiLM generator -> node generator -> head (deterministic MLP or denoising head).

    Buffers: ``step_nodes`` (K, Q) the Q node indices each step generates (Q = 1, or the robots with
    ``parallel_robots``), ``order`` (K * Q,) the same flattened (the generated nodes in generation order),
    ``order_position`` (N,) each node's step (-1 for objects).
    """

    def __init__(self, config: ARGGConfig):
        super().__init__()
        self.topology = GraphTopology(config)
        step_nodes = torch.as_tensor(config.generation_steps(), dtype=torch.long)
        position = torch.full((self.topology.num_nodes,), -1, dtype=torch.long)
        position[step_nodes] = torch.arange(len(step_nodes)).unsqueeze(1)
        self.register_buffer("step_nodes", step_nodes, persistent=False)
        self.register_buffer("order", step_nodes.flatten(), persistent=False)
        self.register_buffer("order_position", position, persistent=False)
        width = config.generator_width
        self.encoder = ObservationEncoder(config, self.topology.num_edge_types)
        self.film = FiLMGenerator(config.hidden_dim, width, config.generator_layers)
        self.generator = NodeGenerator(config, self.topology.num_edge_types)
        if config.head == "deterministic":
            self.head = _mlp(2 * width, width, config.horizon)
        else:
            self.head = DenoisingHead(config.horizon, 2 * width, config.head_hidden_dim, config.head_layers)

    @property
    def num_steps(self) -> int:
        return len(self.step_nodes)

    def step_roles(self, steps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """For generation steps (S,): roles (S, N), generated (S, N) bool, query (S, N) bool."""
        position = self.order_position.unsqueeze(0)
        step = steps.unsqueeze(1)
        generated = (position >= 0) & (position < step)
        query = position == step
        roles = torch.full_like(generated, ROLE_PENDING, dtype=torch.long)
        roles = torch.where(generated, ROLE_GENERATED, torch.where(query, ROLE_QUERY, roles))
        roles = torch.where(position < 0, ROLE_OBJECT, roles)
        return roles, generated, query

    def readouts(
        self,
        values: Tensor,
        known: Tensor | None,
        steps: Tensor,
        encoding: GraphEncoding,
        film: FiLM,
        graph: GraphStructure,
    ) -> Tensor:
        """Query-node readouts (B, S * Q, 2 * width) of generation steps ``steps`` (S,), step by step (the Q query
        nodes of a step in ``step_nodes`` order), all in one batch of B x S graphs.

        ``values`` (B, N, H): node trajectories; step k sees only those of the nodes generated before k (and the
        ``known`` (B, H) executed steps of its query nodes).
        """
        b, n, h = values.shape
        s = len(steps)
        roles, generated, query = self.step_roles(steps)
        visible = generated.view(1, s, n, 1).expand(b, s, n, h)
        if known is not None:
            visible = visible | (query.view(1, s, n, 1) & known.view(b, 1, 1, h))
        graphs = b * s
        embeddings = self.generator(
            values.repeat_interleave(s, 0),
            visible.reshape(graphs, n, h),
            roles.repeat(b, 1),
            encoding.nodes,
            encoding.coords,
            film.repeat_interleave(s),
            self.topology.edge_type,
            graph,
        )  # (B * S, N, width)
        query_nodes = self.step_nodes[steps].repeat(b, 1)  # (B * S, Q)
        query_embedding = embeddings[torch.arange(graphs, device=values.device).unsqueeze(1), query_nodes]
        pooled = masked_mean_pool(embeddings, graph.node_mask).unsqueeze(1).expand_as(query_embedding)
        readout = torch.cat([query_embedding, pooled], dim=-1)  # (B * S, Q, 2 * width)
        return readout.view(b, s * query_nodes.shape[1], -1)


class ARGGPolicy(GraphPolicy):
    """ARGG as a LeRobot policy; batches as :class:`~lerobot_graphdiff.policies.graph_policy.GraphPolicy` says."""

    config_class = ARGGConfig
    name = "argg"

    def build_model(self, config: ARGGConfig) -> ARGGNetwork:
        return ARGGNetwork(config)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Teacher-forced loss of the scored generation steps (:meth:`scored_steps`): MSE of the trajectory, or the
        head's denoising loss; padded and known (inpainted) steps left out, every action entry weighted once."""
        model = self.inference_model  # the live weights while training, the EMA ones for a validation loss
        actions, is_pad = self.action_window(batch)
        graph = model.topology.graph()
        encoding = model.encoder(batch, model.topology, graph)
        film = model.film(encoding.graph)
        clean = model.topology.actions_to_nodes(actions)  # (B, N, H)
        known = self.known_steps(is_pad)
        steps = self.scored_steps(actions.device)
        readout = model.readouts(clean, known, steps, encoding, film, graph)  # (B, M, R): M scored nodes
        scored = model.step_nodes[steps].flatten()  # (M,)
        target = clean[:, scored]  # (B, M, H)
        if self.config.head == "deterministic":
            prediction = model.head(readout)
        else:
            prediction, target = self._denoising_prediction(model.head, readout, target, known)
        weight = ~is_pad if known is None else ~is_pad & ~known  # (B, H)
        weight = weight.unsqueeze(1) * model.topology.node_weight[scored].view(1, -1, 1)  # (B, M, H)
        return weighted_mse(prediction, target, weight, reduction), {}

    def scored_steps(self, device: torch.device) -> Tensor:
        """The generation steps a training batch scores: all K, or ``loss_steps`` of them at random, in order."""
        num_steps = self.model.num_steps
        if self.config.loss_steps is None or self.config.loss_steps >= num_steps:
            return torch.arange(num_steps, device=device)
        return torch.randperm(num_steps)[: self.config.loss_steps].sort().values.to(device)

    def _denoising_prediction(
        self, head: DenoisingHead, readout: Tensor, clean: Tensor, known: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """One random diffusion step per (sample, node): ``head``'s prediction and its target."""
        b, k, h = clean.shape
        noise = torch.randn_like(clean)
        timesteps = torch.randint(0, self.config.num_train_timesteps, (b * k,), device=clean.device)
        noisy = self.noise_scheduler.add_noise(clean.reshape(b * k, h), noise.reshape(b * k, h), timesteps)
        noisy = noisy.view(b, k, h)
        if known is not None:
            noisy = torch.where(known.unsqueeze(1), clean, noisy)
        prediction = head(noisy.reshape(b * k, h), timesteps, readout.reshape(b * k, -1)).view(b, k, h)
        return prediction, (noise if self.config.prediction_type == "epsilon" else clean)

    @torch.no_grad()
    def teacher_forced(self, batch: dict[str, Tensor]) -> Tensor:
        """Deterministic head: every generated node's trajectory prediction (B, K * Q, H), in ``order``, given the
        batch's ground truth."""
        model = self.inference_model
        graph = model.topology.graph()
        encoding = model.encoder(batch, model.topology, graph)
        clean = model.topology.actions_to_nodes(batch[ACTION])
        known = self.batch_known_steps(batch)
        steps = torch.arange(model.num_steps, device=clean.device)
        return model.head(model.readouts(clean, known, steps, encoding, model.film(encoding.graph), graph))

    def sample(
        self,
        observation: dict[str, Tensor],
        noise: Tensor | None = None,
        known_actions: Tensor | None = None,
        known: Tensor | None = None,
        teacher: Tensor | None = None,
    ) -> Tensor:
        """Generate the nodes step by step; returns the whole (B, horizon, A) normalised window.

        ``noise`` (B, K * Q, horizon): the diffusion head's initial samples, one per generated node in ``order``.
        ``teacher`` (B, N, horizon): node trajectories that the later steps see instead of the generated ones (to
        check that generation reproduces teacher forcing); the generated ones are still returned.
        """
        model = self.inference_model
        topology = model.topology
        graph = topology.graph()
        encoding = model.encoder(observation, topology, graph)
        film = model.film(encoding.graph)
        b, device = encoding.nodes.shape[0], encoding.nodes.device
        values = torch.zeros(b, topology.num_nodes, self.config.horizon, device=device)
        generated = torch.zeros_like(values)
        clamp = None
        if known is not None:
            clamp = topology.actions_to_nodes(known_actions).float()
            # A query node sees its executed steps (as in teacher forcing); every other node's stay masked.
            values = torch.where(known.unsqueeze(1), clamp, values)
        if noise is not None and noise.shape != (b, len(model.order), self.config.horizon):
            raise ValueError(
                f"noise must have shape {(b, len(model.order), self.config.horizon)} (one trajectory per generated "
                f"node), got {tuple(noise.shape)}"
            )
        if self.config.head == "diffusion":
            self.noise_scheduler.set_timesteps(self.num_inference_steps)  # once per chunk, shared by every node
        per_step_noise = None if noise is None else noise.view(b, model.num_steps, -1, self.config.horizon)
        for step in range(model.num_steps):
            nodes = model.step_nodes[step]  # (Q,)
            readout = model.readouts(values, known, model.order.new_tensor([step]), encoding, film, graph)  # (B, Q, R)
            if self.config.head == "deterministic":
                trajectory = model.head(readout).float()
            else:
                initial = None if per_step_noise is None else per_step_noise[:, step]  # (B, Q, H)
                trajectory = self._denoise(readout, initial, known, clamp, nodes)
            if clamp is not None:
                trajectory = torch.where(known.unsqueeze(1), clamp[:, nodes], trajectory)
            generated[:, nodes] = trajectory
            values[:, nodes] = trajectory if teacher is None else teacher[:, nodes]
        return topology.nodes_to_actions(generated)

    def _denoise(self, readout: Tensor, noise: Tensor | None, known, clamp, nodes) -> Tensor:
        """The diffusion head's reverse chain for one step's nodes ``nodes`` (Q,), readout (B, Q, R) (float32
        under autocast): (B, Q, H)."""
        head = self.inference_model.head
        b, q, device = readout.shape[0], readout.shape[1], readout.device
        sample = noise if noise is not None else torch.randn(b, q, self.config.horizon, device=device)
        sample = sample.float()
        timesteps = self.noise_scheduler.timesteps
        # The condition of every reverse step, computed once for the nodes: step embedding + projected readout.
        conditions = head.step_encoder(timesteps.to(device))[:, None, None] + head.condition(readout).unsqueeze(0)
        for t, condition in zip(timesteps, conditions, strict=True):
            if clamp is not None:
                sample = torch.where(known.unsqueeze(1), clamp[:, nodes], sample)
            prediction = head.denoise(sample, condition).float()
            sample = self.noise_scheduler.step(prediction, t, sample).prev_sample
        return sample
