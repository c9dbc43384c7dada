"""Open-loop check of a conversion: replay the dataset's joint-velocity actions from each demo's first state.

If the labels and the command range are right, a JOINT_VELOCITY env driven by the converted actions retraces
the demo closely enough to succeed at the task, like the original OSC demo did.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from conversion.parallel import ordered_map
from conversion.robomimic_layout import EP_META_GRIPPER_COMMANDS
from conversion.to_lerobot.replay import StateReplayer
from conversion.to_lerobot.robomimic_reader import RobomimicFile
from lerobot_graphdiff.graph.features import ACTION, CONVERSION_INFO_FILE
from lerobot_graphdiff.graph.spec import ARM_JOINTS_PER_ROBOT, STATE_DIM_PER_ROBOT
from lerobot_graphdiff.sim.grippers import set_gripper_commands


@dataclass
class VerifyReport:
    """Success rate and arm joint tracking error (rad; |q_replay - q_demo| over all steps and joints) of the
    ``num_episodes`` replayed episodes, out of the dataset's ``dataset_episodes``."""

    num_episodes: int
    num_success: int
    mean_tracking_error: float
    max_tracking_error: float
    per_episode: list[dict] = field(default_factory=list)
    dataset_episodes: int | None = None

    @property
    def success_rate(self) -> float:
        return self.num_success / max(self.num_episodes, 1)

    def to_dict(self) -> dict:
        return {**asdict(self), "success_rate": self.success_rate}


def _episode_actions(root: Path) -> dict[int, np.ndarray]:
    import pyarrow.parquet as pq

    tables = [
        pq.read_table(p, columns=["episode_index", "frame_index", ACTION])
        for p in sorted(root.glob("data/*/*.parquet"))
    ]
    out: dict[int, list] = {}
    for table in tables:
        episodes = table["episode_index"].to_numpy()
        frames = table["frame_index"].to_numpy()
        actions = np.stack(table[ACTION].to_numpy(zero_copy_only=False)).astype(np.float64)
        for ep in np.unique(episodes):
            sel = episodes == ep
            out.setdefault(int(ep), []).append((frames[sel], actions[sel]))
    result = {}
    for ep, parts in out.items():
        frames = np.concatenate([f for f, _ in parts])
        actions = np.concatenate([a for _, a in parts])
        result[ep] = actions[np.argsort(frames)]
    return result


def replay_actions(replayer: StateReplayer, demo, actions: np.ndarray) -> tuple[bool, np.ndarray]:
    """Step ``actions`` open-loop from the demo's first state: (succeeded at any step, (T, R*7) joint angles)."""
    env = replayer.env
    replayer.load_model(demo.model_file, force=True)  # a hard reset: fresh controllers for every episode
    replayer.set_state(demo, 0)
    spec = replayer.spec
    commands = demo.ep_meta.get(EP_META_GRIPPER_COMMANDS)
    if commands is not None:  # a demo that starts mid-episode (a pushed one) records its grippers' commands
        set_gripper_commands(env, commands)
    qpos, success = [], False
    for action in actions:
        env.step(action)
        q = replayer.reader.robot_qpos(env.sim).reshape(spec.num_robots, STATE_DIM_PER_ROBOT)
        qpos.append(q[:, :ARM_JOINTS_PER_ROBOT].ravel())
        success = success or bool(env._check_success())
    return success, np.asarray(qpos)


class _EpisodeVerifier:
    """Replays episodes of one source file (a worker of :func:`verify_conversion`, one per process)."""

    def __init__(self, source_path: str):
        self.source = RobomimicFile(source_path)
        self.replayer = StateReplayer(self.source)

    def __call__(self, episode: tuple[str, np.ndarray]) -> tuple[dict, np.ndarray]:
        """(demo name, its converted actions) -> (the episode's row of the report, its |q error| per step and joint)."""
        name, actions = episode
        demo = self.source.read_demo(name)
        success, qpos = replay_actions(self.replayer, demo, actions)
        spec = self.replayer.spec
        demo_q = demo.states[:, 1:][:, self.replayer.reader.robot_qpos_indices].reshape(
            len(demo.states), spec.num_robots, -1
        )
        demo_q = demo_q[:, :, :ARM_JOINTS_PER_ROBOT].reshape(len(demo.states), -1)
        err = np.abs(qpos[:-1] - demo_q[1:]) if len(qpos) > 1 else np.zeros((1, demo_q.shape[1]))
        row = {
            "demo": name,
            "success": success,
            "mean_tracking_error": float(err.mean()),
            "max_tracking_error": float(err.max()),
        }
        return row, err.ravel()

    def close(self) -> None:
        self.replayer.env.close()
        self.source.close()


def evenly_spaced(count: int, at_most: int | None) -> list[int]:
    """``at_most`` indices spread evenly over ``range(count)``, first and last included (all for None)."""
    if at_most is None or at_most >= count:
        return list(range(count))
    if at_most < 1:
        raise ValueError(f"at_most must be >= 1, got {at_most}")
    return sorted({int(i) for i in np.linspace(0, count - 1, at_most).round()})


def verify_conversion(
    root: Path, source_path: str | Path, progress: bool = True, workers: int = 1, episodes: int | None = None
) -> VerifyReport:
    """Replay the episodes of the dataset at ``root`` (converted from the robomimic file ``source_path``) and
    measure them, in ``workers`` processes side by side (the report is the same for any number): all of them, or
    ``episodes`` of them spread evenly over the dataset (:func:`evenly_spaced`)."""
    info = json.loads((Path(root) / CONVERSION_INFO_FILE).read_text())
    actions_by_episode = _episode_actions(Path(root))
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    chosen = [info["episodes"][i] for i in evenly_spaced(len(info["episodes"]), episodes)]
    replays = [(ep["demo"], actions_by_episode[ep["episode_index"]]) for ep in chosen]
    verifier = functools.partial(_EpisodeVerifier, str(source_path))
    results = ordered_map(verifier, replays, workers)
    per_episode, errors = [], []
    for row, err in tqdm(results, total=len(replays), desc="verifying", unit="episode", disable=not progress):
        per_episode.append(row)
        errors.append(err)
    all_err = np.concatenate(errors)
    return VerifyReport(
        num_episodes=len(per_episode),
        num_success=sum(e["success"] for e in per_episode),
        mean_tracking_error=float(all_err.mean()),
        max_tracking_error=float(all_err.max()),
        per_episode=per_episode,
        dataset_episodes=len(info["episodes"]),
    )
