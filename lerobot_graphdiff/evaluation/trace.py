"""Step-by-step traces of a checkpoint's closed-loop episodes: where and how a policy leaves its demonstrations.

A success rate and the milestones (:mod:`lerobot_graphdiff.sim.progress`) say *that* an episode failed and in which
phase; a trace says how. :func:`trace_episodes` runs a checkpoint in the robosuite env exactly as ``lerobot-eval``
does (LeRobot's ``make_env``, env processors and ``preprocess_observation``, the job's evaluation sampler in float32)
one seed at a time, and keeps for every step the observed scene graph (node positions and features, before the
action) and the commanded action, with the episode's milestones and outcome. :func:`first_step_outside` finds the
first command far outside the range of the demonstrations' actions (the checkpoint's own normalisation statistics):
the step from which the policy is extrapolating, i.e. where the episode has left the states it was trained on.

Seed ``s`` starts from the same state as the ``lerobot-eval`` episode of seed ``s``; the policy's own random draws
(a diffusion sampler's noise) come from ``torch.manual_seed(s)`` here, so a stochastic policy's trace is
reproducible but not that evaluation's episode.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_graphdiff.graph.features import ACTION
from lerobot_graphdiff.sim.make import OBJECT_DISTRIBUTIONS

ARRAYS = ("node_positions", "node_features", "actions", "action_low", "action_high")  # EpisodeTrace's array fields


@dataclass
class EpisodeTrace:
    """One closed-loop episode. Row ``t`` of every array is step ``t``: the scene graph the policy observed and the
    action it then sent, in the env's units (per robot: joint velocities / 1.5 rad/s, nominally in [-1, 1], then the
    gripper command), as the env received it, before its controller clips it.

    Attributes:
        seed, objects: the env reset's seed and object distribution (a key of ``OBJECT_DISTRIBUTIONS``).
        node_names: the graph's nodes, in the order of the arrays' node axis.
        action_names: the action vector's entries.
        node_positions: (T, N, 3) world positions (m); node_features: (T, N, F).
        actions: (T, A).
        action_low, action_high: (A,) the range of each action entry in the training data (:func:`action_range`).
        success: whether the env reported success; milestones: milestone -> first step it held, or None.
    """

    seed: int
    objects: str
    node_names: tuple[str, ...]
    action_names: tuple[str, ...]
    node_positions: np.ndarray
    node_features: np.ndarray
    actions: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    success: bool
    milestones: dict[str, int | None]

    @property
    def num_steps(self) -> int:
        return len(self.actions)

    def first_step_outside(self, margin: float = 0.5) -> tuple[int, int] | None:
        """(step, action index) of the first command outside the demos' range (see :func:`first_step_outside`)."""
        return first_step_outside(self.actions, self.action_low, self.action_high, margin)

    def save(self, path: str | Path) -> Path:
        """Write the trace as one ``.npz`` file (arrays as they are, the rest as a JSON ``meta`` entry)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "seed": self.seed,
            "objects": self.objects,
            "node_names": list(self.node_names),
            "action_names": list(self.action_names),
            "success": self.success,
            "milestones": self.milestones,
        }
        with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a path without it
            np.savez_compressed(
                f,
                meta=np.array(json.dumps(meta)),
                **{key: getattr(self, key) for key in ARRAYS},
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> EpisodeTrace:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {key: data[key] for key in ARRAYS}
        meta["node_names"], meta["action_names"] = tuple(meta["node_names"]), tuple(meta["action_names"])
        return cls(**meta, **arrays)


def action_range(postprocessor) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (A,): the smallest and largest value of each action entry in the training data, read
    from the statistics of the checkpoint's action unnormaliser (a graph policy's are widened to its
    ``min_normalization_range``)."""
    for step in postprocessor.steps:
        stats = getattr(step, "stats", None) or {}
        if ACTION in stats and {"min", "max"} <= set(stats[ACTION]):
            return tuple(np.asarray(stats[ACTION][k], dtype=np.float64).reshape(-1) for k in ("min", "max"))
    raise ValueError("the checkpoint's postprocessor has no min/max statistics of 'action'")


def first_step_outside(
    actions: np.ndarray, low: np.ndarray, high: np.ndarray, margin: float = 0.5
) -> tuple[int, int] | None:
    """(step, action index) of the first entry of ``actions`` (T, A) outside [low - m, high + m] with
    m = ``margin`` * (high - low), or not finite, or None when every command stays within it."""
    span = margin * (high - low)
    outside = ~np.isfinite(actions) | (actions < low - span) | (actions > high + span)
    hits = np.argwhere(outside)
    return (int(hits[0, 0]), int(hits[0, 1])) if len(hits) else None


class ClosedLoop:
    """A checkpoint driving the robosuite env exactly as ``lerobot-eval`` does (LeRobot's ``make_env``, env
    processors and ``preprocess_observation``), one step at a time, with the robosuite env in reach between steps.

    ``reset(seed)`` starts the episode ``lerobot-eval`` starts from seed ``seed`` (and seeds torch with it);
    ``act(observation)`` is the policy's command (A,) in the env's units; ``step(action)`` returns the next
    observation and whether the episode ended. ``task`` defaults to the task the checkpoint was trained on (its
    graph topology); a checkpoint without one (LeRobot's ``diffusion``) needs it. ``policy_overrides`` set config
    fields before the policy is built (default: the job's evaluation sampler, in float32). Use as a context manager,
    or call :meth:`close`.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        task: str | None = None,
        objects: str = "randomised",
        episode_length: int | None = None,
        policy_overrides: dict | None = None,
    ):
        from lerobot.envs.factory import make_env, make_env_pre_post_processors

        from lerobot_graphdiff.envs.configuration_robosuite import RobosuiteEnvConfig
        from lerobot_graphdiff.graph.spec import get_task_spec
        from lerobot_graphdiff.pipelines.eval_stage import EVAL_POLICY_FIELDS
        from lerobot_graphdiff.policies.loading import load_policy

        if objects not in OBJECT_DISTRIBUTIONS:
            raise ValueError(f"objects must be one of {sorted(OBJECT_DISTRIBUTIONS)}, got {objects!r}")
        overrides = EVAL_POLICY_FIELDS if policy_overrides is None else policy_overrides
        self.policy, self.preprocessor, self.postprocessor = load_policy(checkpoint, overrides=overrides)
        trained_on = (getattr(self.policy.config, "graph_topology", None) or {}).get("task")
        if task is not None and trained_on is not None and task != trained_on:
            raise ValueError(f"{checkpoint}: the checkpoint was trained on {trained_on}, not {task}")
        self.task = task or trained_on
        if self.task is None:
            raise ValueError(f"{checkpoint}: the checkpoint names no task (no graph topology); pass the task")
        self.objects = objects
        self.spec = get_task_spec(self.task)
        env_cfg = RobosuiteEnvConfig(
            task=self.task, episode_length=episode_length, render_mode=None, **OBJECT_DISTRIBUTIONS[objects]
        )
        self.vector_env = next(iter(next(iter(make_env(env_cfg, n_envs=1, use_async_envs=False).values())).values()))
        self.env_pre, self.env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=self.policy.config)
        self.env = self.vector_env.envs[0]  # the one sub-env, under LeRobot's wrappers
        # What lerobot-eval adds to every observation.
        self._task_strings = list(self.vector_env.call("task_description"))

    @property
    def robosuite_env(self):
        """The robosuite env under the wrappers (its sim holds the current state)."""
        return self.env.get_wrapper_attr("robosuite_env")

    def reset(self, seed: int) -> dict:
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        torch.manual_seed(seed)
        self.policy.reset()
        # NEW_ROLLOUT_OPTION thaws LeRobot's FreezeAfterEpisodeEnd, which replays an ended episode otherwise.
        observation, _ = self.vector_env.reset(seed=[seed], options={NEW_ROLLOUT_OPTION: True})
        return observation

    def act(self, observation: dict) -> np.ndarray:
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(observation)
        batch["task"] = self._task_strings
        batch = self.preprocessor(self.env_pre(batch))
        with torch.inference_mode():
            action = self.postprocessor(self.policy.select_action(batch))
        return self.env_post({ACTION: action})[ACTION].cpu().numpy()[0]

    def step(self, action: np.ndarray) -> tuple[dict, bool]:
        observation, _, terminated, truncated, _ = self.vector_env.step(action[None])
        return observation, bool(terminated[0] or truncated[0])

    def close(self) -> None:
        self.vector_env.close()

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def trace_episodes(
    checkpoint: str | Path,
    seeds: Iterable[int],
    task: str | None = None,
    objects: str = "randomised",
    episode_length: int | None = None,
    policy_overrides: dict | None = None,
) -> Iterator[EpisodeTrace]:
    """The traces of ``checkpoint``'s episodes from ``seeds``, one at a time (each episode runs when it is asked for).

    The arguments are :class:`ClosedLoop`'s. The job evaluates with one policy thread (``OMP_NUM_THREADS=1``): run
    with the same for the job's own floating-point results.
    """
    with ClosedLoop(checkpoint, task, objects, episode_length, policy_overrides) as loop:
        low, high = action_range(loop.postprocessor)
        for seed in seeds:
            observation = loop.reset(seed)
            positions, features, actions = [], [], []
            done = False
            while not done:
                positions.append(observation["graph.node_positions"][0].copy())
                features.append(observation["graph.node_features"][0].copy())
                action = loop.act(observation)
                actions.append(action.astype(np.float32))
                observation, done = loop.step(action)
            milestones = loop.env.get_wrapper_attr("last_episode_milestones")
            if milestones is None:
                raise RuntimeError(f"seed {seed}: the episode ended but the env recorded no milestones")
            yield EpisodeTrace(
                seed=seed,
                objects=objects,
                node_names=loop.spec.node_names,
                action_names=tuple(loop.spec.action_names),
                node_positions=np.stack(positions),
                node_features=np.stack(features),
                actions=np.stack(actions),
                action_low=low,
                action_high=high,
                success=milestones["success"] is not None,  # the env's success check, as its info["is_success"]
                milestones=milestones,
            )
