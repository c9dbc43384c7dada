"""Configuration of the ARGG policy (LeRobot type ``argg``): autoregressive graph generation of the action graph."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_graphdiff.graph.spec import ACTION_DIM_PER_ROBOT
from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig

HEADS = ("deterministic", "diffusion")


@PreTrainedConfig.register_subclass("argg")
@dataclass
class ARGGConfig(GraphPolicyConfig):
    """ARGG (thesis §3.2.3): the action graph is generated one robot node per step (one per robot with
    ``parallel_robots``), base to end-effector.

    Step k sees the EGNN encoding of the observation graph (every node, FiLM from its graph embedding), the
    trajectories of the nodes generated before it, and which node(s) it generates; the nodes not generated yet carry
    no trajectory. It is the reverse of an absorbing chain that removes robot nodes from the end-effector inwards.
    Training is teacher forcing over every step of that chain (or ``loss_steps`` of them) in one batched pass. The
    fields shared with the other graph policies are documented in
    :class:`~lerobot_graphdiff.policies.graph_config.GraphPolicyConfig`; the denoising schedule there is used by the
    ``diffusion`` head only.

    Args:
        head: what predicts a node's H-step trajectory from its embedding:
            ``deterministic`` (the thesis: MSE regression; one trajectory per observation) or ``diffusion`` (a small
            per-node denoising MLP, DDPM-trained, sampled with ``noise_scheduler_type`` / ``num_inference_steps``;
            models a distribution).
        node_order: node names in generation order (every action-carrying node once); empty for the thesis order
            (the topology's robot node order: per robot, joint 1 ... joint 7, then the fingers; robot 0 first).
        parallel_robots: generate the robots side by side (beyond the thesis): step k generates the k-th node of
            every robot's part of ``node_order`` at once, so a two-arm graph takes 9 steps instead of 18. Each
            robot's node then sees the nodes of both robots generated at earlier steps, not the other robot's node
            of its own step. The same as the default with one robot.
        generator_layers: FiLM-conditioned EGCL rounds of the generator (thesis: 2).
        generator_hidden_dim: width of the generator (None: ``hidden_dim``); the generator runs once per step on
            every step's graph in training, so it is the main cost of a training step.
        head_hidden_dim, head_layers: width and residual blocks of the diffusion head.
        loss_steps: how many generation steps each training batch scores, drawn at random per batch without
            replacement (None: every step). Each step's teacher-forced loss needs only the ground truth, so fewer
            steps make a training step cheaper without changing what a step learns: the training cost grows
            with steps x nodes, 18 x 21 on TwoArmTransport against 9 x 10 on Lift (9 x 21 with
            ``parallel_robots``, each step scoring two nodes).
    """

    head: str = "deterministic"
    node_order: list[str] | None = None
    parallel_robots: bool = False
    generator_layers: int = 2
    generator_hidden_dim: int | None = None
    head_hidden_dim: int = 256
    head_layers: int = 3
    loss_steps: int | None = None

    # The diffusion head samples with a few DDIM steps by default.
    noise_scheduler_type: str = "DDIM"
    num_inference_steps: int | None = 10

    def validate_own_fields(self) -> None:
        self._check_choice("head", HEADS)
        self._check_positive("generator_layers", "head_hidden_dim", "head_layers")
        if self.generator_hidden_dim is not None:
            self._check_positive("generator_hidden_dim")
        if self.loss_steps is not None:
            self._check_positive("loss_steps")
        if self.head == "diffusion" and self.head_hidden_dim % 2:
            raise ValueError(
                f"ARGGConfig.head_hidden_dim must be even with head='diffusion' (its sinusoidal step embedding), "
                f"got {self.head_hidden_dim}"
            )

    @property
    def generator_width(self) -> int:
        return self.generator_hidden_dim or self.hidden_dim

    def validate_topology(self) -> None:
        super().validate_topology()
        steps = len(self.generation_steps())
        if self.loss_steps is not None and self.loss_steps > steps:
            raise ValueError(f"ARGGConfig.loss_steps is {self.loss_steps}, but this graph has {steps} generation steps")

    def generation_order(self) -> list[int]:
        """Node indices in generation order; a ValueError says what is wrong with ``node_order``."""
        names = self.graph_topology["node_names"]
        carriers = [i for i, entry in enumerate(self.graph_topology["action_index"]) if entry >= 0]
        if not self.node_order:
            return carriers
        unknown = [name for name in self.node_order if name not in names]
        if unknown:
            raise ValueError(f"ARGGConfig.node_order names nodes the graph lacks: {unknown} (nodes: {names})")
        order = [names.index(name) for name in self.node_order]
        if sorted(order) != carriers:
            raise ValueError(
                f"ARGGConfig.node_order must list every action-carrying node exactly once: "
                f"{[names[i] for i in carriers]}, got {self.node_order}"
            )
        return order

    def generation_steps(self) -> list[list[int]]:
        """The node indices each generation step generates: one node per step in :meth:`generation_order`, or
        with ``parallel_robots`` one node of every robot (robot 0's first)."""
        order = self.generation_order()
        if not self.parallel_robots:
            return [[node] for node in order]
        action_index = self.graph_topology["action_index"]
        robot = {node: action_index[node] // ACTION_DIM_PER_ROBOT for node in order}
        per_robot = [[node for node in order if robot[node] == r] for r in sorted(set(robot.values()))]
        if len({len(nodes) for nodes in per_robot}) > 1:
            raise ValueError(
                f"ARGGConfig.parallel_robots needs the same number of action nodes per robot, got "
                f"{[len(nodes) for nodes in per_robot]}"
            )
        return [list(step) for step in zip(*per_robot, strict=True)]
