"""The LeRobot policy plumbing every graph policy shares: topology from the dataset, EMA weights, the
observation / action / executed-action queues of receding-horizon control, and the known (already executed)
steps of a window used by last-action inpainting.

A policy subclasses :class:`GraphPolicy` and implements :meth:`GraphPolicy.build_model`, ``forward`` (the
training loss) and :meth:`GraphPolicy.sample` (one whole action window from one observation history).
"""

from __future__ import annotations

import abc
import copy
import logging
from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION
from safetensors import safe_open
from torch import Tensor, nn

from lerobot_graphdiff.graph.features import ACTION_IS_PAD, OBS_NODE_FEATURES, read_topology
from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig
from lerobot_graphdiff.policies.graph_model import make_noise_scheduler


def ensure_topology(config: GraphPolicyConfig, dataset_meta=None) -> None:
    """Fill ``config.graph_topology`` from the dataset's meta/graph_topology.json if it is not set yet."""
    if config.graph_topology is not None:
        return
    if dataset_meta is None:
        raise ValueError(
            f"{type(config).__name__}.graph_topology is empty and no dataset_meta was given: build the policy from a "
            "dataset converted by graphdiff-convert (make_policy passes its metadata) or set graph_topology"
        )
    config.graph_topology = read_topology(dataset_meta.root)


def weighted_mse(prediction: Tensor, target: Tensor, weight: Tensor, reduction: str = "mean") -> Tensor:
    """Mean squared error weighted by ``weight`` (same shape; 0 leaves an entry out): one value, or one per sample
    with ``reduction="none"``. Computed in float32 whatever the inputs' dtypes: under float16 autocast (``use_amp``
    on a GPU) a float16 sum of the weights overflows from ~65k entries, a batch of a few hundred windows."""
    prediction, target, weight = prediction.float(), target.float(), weight.float()
    squared_error = (prediction - target).pow(2) * weight
    if reduction == "none":
        return squared_error.flatten(1).sum(1) / weight.flatten(1).sum(1).clamp(min=1e-6)
    return squared_error.sum() / weight.sum().clamp(min=1e-6)


class GraphPolicy(PreTrainedPolicy):
    """Base of the graph policies (expects batches already normalised by the policy's preprocessor).

    Batch contract of ``forward`` (training): ``observation.graph.node_features`` (B, n_obs_steps, N, F),
    ``observation.graph.node_positions`` (B, n_obs_steps, N, 3) [+ ``..._standardized`` (B, n_obs_steps, N, 3)],
    ``action`` (B, horizon, A), ``action_is_pad`` (B, horizon) bool.

    ``self.model`` is the trained network (with a ``topology`` :class:`GraphTopology` and an ``encoder``
    :class:`ObservationEncoder`); with ``use_ema`` ``self.ema_model`` is its moving average, used in eval mode.

    Online and offline inference are separate calls: :meth:`select_action` keeps the observation history in
    queues (call :meth:`reset` on env reset); :meth:`predict_action_chunk` uses only the batch it is given.
    """

    config_class = GraphPolicyConfig
    name = "graph_policy"

    def __init__(self, config: GraphPolicyConfig, dataset_meta=None, **kwargs):
        super().__init__(config)
        ensure_topology(config, dataset_meta)
        config.validate_features()
        self.config = config
        self.model = self.build_model(config)
        self.ema_model = copy.deepcopy(self.model).requires_grad_(False) if config.use_ema else None
        if config.compile_model:
            # Each part in place (nn.Module.compile): the state dict keeps its keys, so checkpoints do not change.
            for part in self.model.children():
                part.compile()
        self.register_buffer("ema_steps", torch.zeros((), dtype=torch.long))
        self.noise_scheduler = make_noise_scheduler(config)
        self.num_inference_steps = config.num_inference_steps or config.num_train_timesteps
        self.reset()

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """LeRobot's load; a checkpoint without EMA weights (trained with ``use_ema=False``) loaded under
        ``use_ema=True`` starts its EMA from the loaded weights instead of keeping random ones."""
        model = super()._load_as_safetensor(model, model_file, map_location, strict)
        if model.ema_model is not None:
            with safe_open(model_file, framework="pt") as saved:
                has_ema = any(key.startswith("ema_model.") for key in saved.keys())
            if not has_ema:
                logging.warning("%s holds no EMA weights: the EMA starts from the loaded weights", model_file)
                model.ema_model.load_state_dict(model.model.state_dict())
        return model

    @abc.abstractmethod
    def build_model(self, config: GraphPolicyConfig) -> nn.Module:
        """The network, with ``topology`` and ``encoder`` attributes."""

    @abc.abstractmethod
    def sample(
        self,
        observation: dict[str, Tensor],
        noise: Tensor | None = None,
        known_actions: Tensor | None = None,
        known: Tensor | None = None,
    ) -> Tensor:
        """The whole (B, horizon, A) normalised action window for (B, n_obs_steps, ...) observations.

        ``known`` (B, horizon) bool marks steps whose values ``known_actions`` (B, horizon, A) gives (inpainting);
        ``noise`` replaces the policy's initial random draw (its shape is the policy's)."""

    @property
    def inference_model(self) -> nn.Module:
        """The EMA weights in eval mode, the live ones while training."""
        return self.ema_model if (self.ema_model is not None and not self.training) else self.model

    # --- LeRobot policy API -------------------------------------------------------------------------------
    def get_optim_params(self):
        return self.model.parameters()

    def reset(self):
        """Clear the observation, action and executed-action queues (call on env reset)."""
        self._queues = {key: deque(maxlen=self.config.n_obs_steps) for key in self.model.encoder.observation_keys}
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

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """(B, n_action_steps, A) normalised actions from the current step, for the observation history in ``batch``.

        ``batch`` holds (B, n_obs_steps, ...) observations ((B, ...) when n_obs_steps is 1) and, for inpainting,
        optionally the window's ``action`` / ``action_is_pad`` (the executed steps are then clamped to them). The
        queues of :meth:`select_action` are neither read nor changed.
        """
        keys = self.model.encoder.observation_keys
        observation = {k: batch[k] for k in keys if k in batch}
        if observation[OBS_NODE_FEATURES].ndim == 3 and self.config.n_obs_steps == 1:
            observation = {k: v.unsqueeze(1) for k, v in observation.items()}
        if observation[OBS_NODE_FEATURES].shape[1] != self.config.n_obs_steps:
            raise ValueError(
                f"predict_action_chunk expects (B, n_obs_steps={self.config.n_obs_steps}, ...) observations, got "
                f"{OBS_NODE_FEATURES} of shape {tuple(observation[OBS_NODE_FEATURES].shape)}: pass the history, or "
                "call select_action step by step (it keeps the history itself)"
            )
        known = self.batch_known_steps(batch)
        return self._chunk(observation, noise, batch[ACTION] if known is not None else None, known)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One (B, A) normalised action for the current observation ``batch`` (B, ...); the policy keeps the
        observation history and generates a new chunk every ``n_action_steps`` calls."""
        self._queues = populate_queues(self._queues, {k: batch[k] for k in self.model.encoder.observation_keys})
        if len(self._queues[ACTION]) == 0:
            observation = {k: torch.stack(list(self._queues[k]), dim=1) for k in self.model.encoder.observation_keys}
            known_actions, known = self._executed_window(observation[OBS_NODE_FEATURES])
            self._queues[ACTION].extend(self._chunk(observation, noise, known_actions, known).transpose(0, 1))
        action = self._queues[ACTION].popleft()
        self._executed.append(action)
        return action

    # --- windows -------------------------------------------------------------------------------------------
    def action_window(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The training batch's ``action`` (B, horizon, A) and ``action_is_pad`` (B, horizon), shape-checked."""
        actions, is_pad = batch[ACTION], batch[ACTION_IS_PAD]
        if actions.shape[1] != self.config.horizon:
            raise ValueError(
                f"batch[{ACTION!r}] has {actions.shape[1]} steps, the config's horizon is {self.config.horizon}"
            )
        return actions, is_pad

    def _chunk(self, observation, noise, known_actions, known) -> Tensor:
        actions = self.sample(observation, noise=noise, known_actions=known_actions, known=known)
        start = self.config.n_obs_steps - 1
        return actions[:, start : start + self.config.n_action_steps]

    def known_steps(self, is_pad: Tensor) -> Tensor | None:
        """(B, H) bool: the window's past (already executed, not padded) steps, given when inpainting."""
        if not self.config.inpaint_last_action:
            return None
        past = torch.arange(is_pad.shape[1], device=is_pad.device) < self.config.n_obs_steps - 1
        return past.unsqueeze(0) & ~is_pad

    def batch_known_steps(self, batch: dict[str, Tensor]) -> Tensor | None:
        """:meth:`known_steps` of a batch's ``action`` window (None without one); a window without
        ``action_is_pad`` counts as unpadded."""
        if not self.config.inpaint_last_action or ACTION not in batch:
            return None
        is_pad = batch.get(ACTION_IS_PAD)
        if is_pad is None:
            is_pad = torch.zeros(batch[ACTION].shape[:2], dtype=torch.bool, device=batch[ACTION].device)
        return self.known_steps(is_pad)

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
