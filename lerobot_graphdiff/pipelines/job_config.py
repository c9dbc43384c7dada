"""What a job trains and how big it is: the policies, their lerobot-train JSON configs, and the job sizes."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

from lerobot_graphdiff.resources import config_dir

# Found from this file, not the current directory: the repository's configs/, or the installed copy.
CONFIG_DIR = config_dir()
POLICIES = {"graphddpm": "GraphDDPM", "argg": "ARGG"}  # --policy -> the name the job prints
DEFAULT_POLICY = "argg"  # the policy with a tuned config for every task (docs/results.md)
FALLBACK_TASK = "Lift"  # every policy has a Lift config; other tasks use it until they have their own


@dataclass(frozen=True)
class JobSize:
    """How big each stage is."""

    num_demos: int
    train_steps: int | None  # None: the config's own ``steps`` (each shipped config holds its measured length)
    batch_size: int
    eval_episodes: int
    eval_batch_size: int
    episode_length: int | None  # None: the env's default (robomimic's rollout horizon)
    policy_overrides: tuple[str, ...] = ()
    task_demos: tuple[tuple[str, int], ...] = ()  # (task, demos) where a task's count is not ``num_demos``

    def steps_for(self, config: Path) -> int:
        """Training steps at this size with lerobot-train JSON ``config``."""
        return self.train_steps or config_train_steps(config)

    def demos_for(self, task: str) -> int:
        """Demos a job of this size generates for ``task``."""
        return dict(self.task_demos).get(task, self.num_demos)

    def demos_help(self) -> str:
        """The ``--num-demos`` help line of the commands that run jobs of this size."""
        per_task = "".join(f"; {task}: {count}" for task, count in self.task_demos)
        return f"scripted demos to generate (default: {self.num_demos}{per_task})"


# Training lengths live in the configs' ``steps``; docs/results.md has the measurements behind each.
FULL = JobSize(
    num_demos=200,
    train_steps=None,
    batch_size=64,
    eval_episodes=50,
    eval_batch_size=10,
    episode_length=None,
    policy_overrides=(),
    # Square: 52 % with 200 demos and 64 % with 400 (40000 steps), 84 % with 800 (50000 steps): docs/results.md.
    task_demos=(("NutAssemblySquare", 800),),
)
QUICK = JobSize(
    num_demos=2,  # the fewest with a held-out demo (robomimic's 90/10 split keeps one)
    train_steps=4,
    batch_size=8,
    eval_episodes=2,
    eval_batch_size=2,
    episode_length=20,
    policy_overrides=("--policy.hidden_dim=32", "--policy.num_inference_steps=4"),
)


def default_config(policy: str, task: str, config_dir: Path | None = None) -> Path:
    """``<config_dir>/<policy>_<task lower-case>.json`` (default :data:`CONFIG_DIR`), or the policy's Lift config
    (saying so) where the task has no config of its own; FileNotFoundError naming both paths where neither exists."""
    config_dir = config_dir or CONFIG_DIR
    own = config_dir / f"{policy}_{task.lower()}.json"
    if own.is_file():
        return own
    fallback = config_dir / f"{policy}_{FALLBACK_TASK.lower()}.json"
    if not fallback.is_file():
        raise FileNotFoundError(
            f"no lerobot-train config for --policy {policy}: neither {own} nor {fallback} exists; pass --config"
        )
    print(f"note: {own} does not exist: {task} trains with the {FALLBACK_TASK} config {fallback}", flush=True)
    return fallback


def _config_value(config: Path, *keys: str, what: str):
    """The value at ``keys`` of lerobot-train JSON ``config``; ValueError naming the file and ``what`` is missing."""
    try:
        value = json.loads(config.read_text())
        for key in keys:
            value = value[key]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--config {config}: not a readable lerobot-train JSON config with {what} ({err})") from err
    return value


def config_train_steps(config: Path) -> int:
    """The ``steps`` of lerobot-train JSON ``config``; ValueError naming the file where it has none."""
    steps = _config_value(config, "steps", what="steps")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"--config {config}: steps must be a positive integer, got {steps!r}")
    return steps


def config_seed(config: Path) -> int | None:
    """The training seed of lerobot-train JSON ``config``: its ``seed``, else lerobot-train's default."""
    from lerobot.configs.train import TrainPipelineConfig

    default = next(f.default for f in fields(TrainPipelineConfig) if f.name == "seed")
    return json.loads(config.read_text()).get("seed", default)


def check_config_policy(config: Path, policy: str) -> None:
    """ValueError unless ``config`` is a readable lerobot-train JSON config of policy type ``policy``."""
    kind = _config_value(config, "policy", "type", what="a policy.type")
    if kind != policy:
        raise ValueError(f"--config {config} trains policy type {kind!r}, not --policy {policy}: pass --policy {kind}")


def choose_config(config: Path | None, policy: str, task: str) -> Path:
    """``config`` (default :func:`default_config`) checked to train ``policy`` (:func:`check_config_policy`) for
    a number of steps (:func:`config_train_steps`); FileNotFoundError or ValueError saying what is wrong."""
    config = config or default_config(policy, task)
    check_config_policy(config, policy)
    config_train_steps(config)
    return config
