"""Configuration of the GraphDDPM policy (LeRobot type ``graphddpm``)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig


@PreTrainedConfig.register_subclass("graphddpm")
@dataclass
class GraphDDPMConfig(GraphPolicyConfig):
    """GraphDDPM (thesis §GraphDDPM): EGNN encoder -> per-graph FiLM -> EGNN noise predictor on joint nodes.

    Every field but ``denoiser_layers`` is shared with the other graph policies and documented in
    :class:`~lerobot_graphdiff.policies.graph_config.GraphPolicyConfig` (time layout, graph, encoder, denoising
    schedule, EMA, presets). With ``inpaint_last_action`` the executed steps are clamped to their known values
    throughout the reverse chain.

    Args:
        denoiser_layers: FiLM-conditioned EGCL rounds of the noise predictor.
    """

    denoiser_layers: int = 3

    def validate_own_fields(self) -> None:
        self._check_positive("denoiser_layers")
        if self.hidden_dim % 2:
            raise ValueError(
                f"GraphDDPMConfig.hidden_dim must be even (sinusoidal step embedding), got {self.hidden_dim}"
            )
