"""Configuration shared by the project's graph policies (GraphDDPM, ARGG): the time layout, the scene graph,
the observation encoder, the denoising schedule, EMA and the training presets.

A policy's own config subclasses :class:`GraphPolicyConfig`, registers its type and adds its own fields;
``__post_init__`` validates everything here and calls :meth:`GraphPolicyConfig.validate_own_fields`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import DiffuserSchedulerConfig
from lerobot.utils.constants import ACTION

from lerobot_graphdiff.graph.features import OBS_NODE_FEATURES, OBS_NODE_POSITIONS
from lerobot_graphdiff.graph.spec import TOPOLOGY_CHANGES, TOPOLOGY_VERSION
from lerobot_graphdiff.nn.egnn import MessageGeometry
from lerobot_graphdiff.training.optim import FusedAdamWConfig

NOISE_SCHEDULERS = ("DDPM", "DDIM")
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")
PREDICTION_TYPES = ("epsilon", "sample")
GRAPH_INPUTS = (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)
TOPOLOGY_KEYS = ("version", "node_names", "edge_index", "edge_types", "edge_type_names", "action_index")


@dataclass
class GraphPolicyConfig(PreTrainedConfig):
    """Fields and checks every graph policy shares (not a policy type itself).

    Inputs: ``observation.graph.node_features`` (N, F) and ``observation.graph.node_positions`` (N, 3) over
    ``n_obs_steps``; output: ``action`` over ``horizon`` steps. Each robot node carries one action entry (the
    two fingers of a robot share the gripper entry); object nodes carry none.

    Time layout (as LeRobot's ``diffusion``): the action window starts at the oldest observation step, the
    executed chunk is ``n_action_steps`` actions from the current step (index ``n_obs_steps - 1``).
    With ``inpaint_last_action`` the past steps of the window (the actions already executed) are given to the
    policy as known values (in training the dataset's, online the executed ones) and are not predicted.

    ``graph_topology`` is the dataset's ``meta/graph_topology.json``; it is filled in when the policy is built
    from a dataset and saved in config.json, so a checkpoint needs no dataset.

    Args (beyond LeRobot's common ones):
        hidden_dim, encoder_layers: width and EGCL rounds of the observation encoder.
        node_id_embed_dim, max_node_ids: node-id embedding size and table size.
        edge_type_embed_dim: edge-type embedding size.
        encoder_update_coords: whether the encoder's EGCL rounds update the node coordinates.
        edge_directions: the EGCL messages also see the relative vectors, not only the distances
            (:class:`~lerobot_graphdiff.nn.MessageGeometry`).
        standardized_positions: the encoder's node inputs also get each node's position standardised by that node's
            own dataset mean and std (per axis, after the base-relative isotropic scaling; made by the preprocessor).
            The EGNN coordinates keep the geometry; these inputs make a few centimetres of cube displacement a
            change of ~1 instead of ~0.06, which the network otherwise learns to use far too slowly.
        noise_scheduler_type: "DDPM" or "DDIM" (diffusers). num_train_timesteps: K.
        num_inference_steps: reverse steps at inference (None: K).
        beta_schedule / beta_start / beta_end, prediction_type, clip_sample / clip_sample_range: as diffusers.
        use_ema, ema_decay: exponential moving average of the weights (updated in ``update()``, used in eval mode).
        min_normalization_range: smallest (max - min) range used to min-max normalise a node feature or action
            entry; near-constant entries (e.g. unused rotation components) would otherwise amplify noise.
    """

    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8

    # The node features are STATE features; node positions are scaled geometrically by the preprocessor instead.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"STATE": NormalizationMode.MIN_MAX, "ACTION": NormalizationMode.MIN_MAX}
    )
    # Frames at each episode's end that training never samples; None: derived as LeRobot's diffusion does,
    # horizon - n_action_steps - n_obs_steps + 1 (at least 0). The loss masks padded steps, so a window that
    # runs past the episode's end still teaches its valid steps.
    drop_n_last_frames: int | None = None

    graph_topology: dict | None = None

    # Observation encoder.
    hidden_dim: int = 256
    encoder_layers: int = 3
    node_id_embed_dim: int = 16
    max_node_ids: int = 30
    edge_type_embed_dim: int = 16
    encoder_update_coords: bool = True
    edge_directions: bool = True
    standardized_positions: bool = False

    # Denoising schedule (diffusers).
    noise_scheduler_type: str = "DDPM"
    num_train_timesteps: int = 100
    num_inference_steps: int | None = None
    beta_schedule: str = "squaredcos_cap_v2"
    # Used by the linear schedules only (None: diffusers' 0.0001 / 0.02); the cosine schedule has no such ends.
    beta_start: float | None = None
    beta_end: float | None = None
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    inpaint_last_action: bool = False

    use_ema: bool = True
    ema_decay: float = 0.995

    min_normalization_range: float = 0.1

    # torch.compile of the trained network's parts (LeRobot diffusion's ``compile_model``): the first steps pay for
    # compilation (~20 s on 2 CPU cores), each later training step is cheaper (docs/performance.md). The EMA weights,
    # which evaluation uses when ``use_ema``, stay eager.
    compile_model: bool = False

    # Training presets.
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 10.0
    scheduler_name: str = "cosine"
    scheduler_warmup_steps: int = 500

    def __post_init__(self):
        super().__post_init__()
        self._check_positive(
            "n_obs_steps",
            "horizon",
            "n_action_steps",
            "hidden_dim",
            "node_id_embed_dim",
            "max_node_ids",
            "edge_type_embed_dim",
            "num_train_timesteps",
        )
        if self.encoder_layers < 0:
            raise ValueError(f"{type(self).__name__}.encoder_layers must be >= 0, got {self.encoder_layers}")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            raise ValueError(
                f"n_action_steps={self.n_action_steps} does not fit: the chunk starts at the current step, so "
                f"n_action_steps must be <= horizon - n_obs_steps + 1 = {self.horizon - self.n_obs_steps + 1}"
            )
        if self.drop_n_last_frames is None:
            self.drop_n_last_frames = max(0, self.horizon - self.n_action_steps - self.n_obs_steps + 1)
        elif self.drop_n_last_frames < 0:
            raise ValueError(f"drop_n_last_frames must be >= 0 (or None to derive it), got {self.drop_n_last_frames}")
        self._check_choice("noise_scheduler_type", NOISE_SCHEDULERS)
        self._check_choice("beta_schedule", BETA_SCHEDULES)
        if self.beta_schedule == "squaredcos_cap_v2":
            given = [name for name in ("beta_start", "beta_end") if getattr(self, name) is not None]
            if given:
                raise ValueError(
                    f"{', '.join(given)} has no effect under beta_schedule='squaredcos_cap_v2' (the cosine schedule "
                    "is fixed by num_train_timesteps): drop it, or choose a 'linear' / 'scaled_linear' schedule"
                )
        self._check_choice("prediction_type", PREDICTION_TYPES)
        if self.num_inference_steps is not None and not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps={self.num_inference_steps} must be in [1, num_train_timesteps="
                f"{self.num_train_timesteps}] (or None for num_train_timesteps)"
            )
        if self.inpaint_last_action and self.n_obs_steps < 2:
            raise ValueError(
                "inpaint_last_action needs n_obs_steps >= 2: the window's first step is then the last executed action"
            )
        action_mode = NormalizationMode(self.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY))
        if self.clip_sample and action_mode in (NormalizationMode.MEAN_STD, NormalizationMode.IDENTITY):
            raise ValueError(
                f"clip_sample clips the denoised actions to +-{self.clip_sample_range}, the range of a min-max or "
                f"quantile normalisation; with ACTION normalised by {action_mode.value} it would cut real actions: "
                "set clip_sample=false"
            )
        if not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), got {self.ema_decay}")
        if self.min_normalization_range <= 0:
            raise ValueError(f"min_normalization_range must be > 0, got {self.min_normalization_range}")
        self.validate_own_fields()
        if self.graph_topology is not None:
            self.validate_topology()

    def validate_own_fields(self) -> None:
        """Checks of the subclass's own fields (called by ``__post_init__``)."""

    def _check_positive(self, *names: str) -> None:
        for name in names:
            if getattr(self, name) < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be >= 1, got {getattr(self, name)}")

    def _check_choice(self, name: str, choices: tuple[str, ...]) -> None:
        if getattr(self, name) not in choices:
            raise ValueError(
                f"{type(self).__name__}.{name} must be one of {list(choices)}, got {getattr(self, name)!r}"
            )

    def validate_topology(self) -> None:
        """Check ``graph_topology`` (the dataset's meta/graph_topology.json) is complete and fits this config."""
        missing = [k for k in TOPOLOGY_KEYS if k not in self.graph_topology]
        if missing:
            raise ValueError(f"graph_topology lacks {missing}: it must be a dataset's meta/graph_topology.json")
        version = self.graph_topology["version"]
        if version > TOPOLOGY_VERSION:
            raise ValueError(
                f"graph_topology is version {version}, newer than this lerobot_graphdiff's graphs (version "
                f"{TOPOLOGY_VERSION}): upgrade lerobot_graphdiff"
            )
        if version < TOPOLOGY_VERSION:
            since = "; ".join(f"{v}: {TOPOLOGY_CHANGES[v]}" for v in sorted(TOPOLOGY_CHANGES) if v > version)
            raise ValueError(
                f"graph_topology is version {version}, but this lerobot_graphdiff builds version {TOPOLOGY_VERSION} "
                f"graphs (since then: {since}): convert the dataset again with graphdiff-convert and retrain"
            )
        num_nodes = len(self.graph_topology["node_names"])
        if num_nodes > self.max_node_ids:
            raise ValueError(
                f"the graph has {num_nodes} nodes but max_node_ids={self.max_node_ids}: raise max_node_ids"
            )
        if len(self.graph_topology["action_index"]) != num_nodes:
            raise ValueError("graph_topology: action_index must have one entry per node")
        if max(self.graph_topology["action_index"]) < 0:
            raise ValueError("graph_topology: no node carries an action (action_index all -1)")
        node_mask = self.graph_topology.get("node_mask")
        if node_mask is not None:
            if len(node_mask) != num_nodes:
                raise ValueError("graph_topology: node_mask must have one entry per node")
            padding = {n for n, present in enumerate(node_mask) if not present}
            if any(self.graph_topology["action_index"][n] >= 0 for n in padding) or any(
                n in padding for edge in zip(*self.graph_topology["edge_index"]) for n in edge
            ):
                raise ValueError("graph_topology: a padding node (node_mask False) may carry no action and no edge")

    @property
    def num_nodes(self) -> int:
        return len(self.graph_topology["node_names"])

    def get_optimizer_preset(self) -> FusedAdamWConfig:
        return FusedAdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name=self.scheduler_name, num_warmup_steps=self.scheduler_warmup_steps)

    def message_geometry(self) -> MessageGeometry:
        """What the EGCL messages see."""
        return MessageGeometry(self.edge_directions)

    def validate_features(self) -> None:
        """Check the dataset features against the graph (called once the topology is known), and keep only the
        inputs the policy reads (the graph columns): a converted dataset's ``observation.state`` and
        ``observation.environment_state`` are not inputs of a graph policy, nor of its processors."""
        policy = type(self).__name__.removesuffix("Config")
        for key in GRAPH_INPUTS:
            if key not in self.input_features:
                raise ValueError(
                    f"{policy} needs the input feature {key!r} (got {sorted(self.input_features)}): "
                    "train on a dataset converted by graphdiff-convert"
                )
        self.input_features = {key: self.input_features[key] for key in GRAPH_INPUTS}
        if self.action_feature is None or ACTION not in self.output_features:
            raise ValueError(f"{policy} needs the output feature {ACTION!r}, got {sorted(self.output_features)}")
        if self.graph_topology is None:
            raise ValueError("graph_topology is not set: build the policy from a graphdiff-convert dataset")
        self.validate_topology()
        n = self.num_nodes
        features_shape = tuple(self.input_features[OBS_NODE_FEATURES].shape)
        positions_shape = tuple(self.input_features[OBS_NODE_POSITIONS].shape)
        if len(features_shape) != 2 or features_shape[0] != n:
            raise ValueError(
                f"{OBS_NODE_FEATURES} has shape {features_shape}, expected ({n}, F) for the {n}-node graph"
            )
        if positions_shape != (n, 3):
            raise ValueError(f"{OBS_NODE_POSITIONS} has shape {positions_shape}, expected ({n}, 3)")
        action_dim = self.action_feature.shape
        if len(action_dim) != 1 or max(self.graph_topology["action_index"]) >= action_dim[0]:
            raise ValueError(
                f"{ACTION} has shape {tuple(action_dim)} but the topology's action_index refers to entry "
                f"{max(self.graph_topology['action_index'])}"
            )

    @property
    def node_feature_dim(self) -> int:
        return self.input_features[OBS_NODE_FEATURES].shape[1]

    @property
    def observation_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None
