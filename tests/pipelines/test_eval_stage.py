"""The job's evaluation stage: a real lerobot-eval counting unstable episodes, in float32 for an autocast policy."""

import json
import re
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines.data_stages import PreparedData
from lerobot_graphdiff.pipelines.eval_stage import count_unstable_episodes, evaluate_policy
from lerobot_graphdiff.pipelines.training_stage import train_policy

# What RobosuiteGraphEnv logs through lerobot-eval's logging set-up when an episode goes unstable.
UNSTABLE_LOG = (
    "INFO 2026-12-12 07:50:23 ot_eval.py:760 Making policy.\n"
    "WARNING 2026-12-12 07:50:30 suite_env.py:238 Lift: simulation unstable at step 3 (non-finite action "
    "[nan, nan]): episode ends as a failure\n"
    "Stepping through eval batches: 50%|█████     | 1/2\n"
    "WARNING 2026-12-12 07:50:31 suite_env.py:238 Lift: simulation unstable at step 17 (MuJoCo reported a "
    "non-finite or huge qpos/qvel/qacc/ctrl): episode ends as a failure\n"
)


def test_count_unstable_episodes_counts_the_envs_warnings():
    assert count_unstable_episodes(UNSTABLE_LOG) == 2
    assert count_unstable_episodes("INFO ... pc_success: 50.0\n") == 0


def _one_step_checkpoint(tmp_path: Path, lift_dataset, flags: list[str]) -> Path:
    """A GraphDDPM checkpoint with ``flags``: one step of the job's ``train_policy`` on Lift's train split."""
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    train = episodes_in_mask(lift_dataset.root, "train")
    data = PreparedData("Lift", lift_dataset.source, lift_dataset.root, lift_dataset.repo_id, train, None, None)
    policy_args = ["--policy.type=graphddpm", *flags]
    return train_policy(
        data, tmp_path / "train", tmp_path / "train.log", steps=1, batch_size=4, policy_args=policy_args
    )


@pytest.mark.slow
def test_a_real_lerobot_eval_counts_the_episodes_that_ended_unstable(tmp_path, lift_dataset, tiny_graphddpm_flags):
    """A checkpoint with NaN weights acts NaN, which the env flags as unstable at the first step of each episode.
    3 episodes with batch 2: the eval batch becomes 1, so lerobot-eval runs (and logs) exactly 3 episodes."""
    from safetensors.torch import load_file, save_file

    checkpoint = _one_step_checkpoint(tmp_path, lift_dataset, tiny_graphddpm_flags)
    weights = checkpoint / "model.safetensors"
    save_file({k: v.float().fill_(float("nan")).to(v.dtype) for k, v in load_file(weights).items()}, weights)

    log = tmp_path / "eval.log"
    info = evaluate_policy(
        checkpoint, "Lift", tmp_path / "eval", log, episodes=3, batch_size=2, seed=0, episode_length=5
    )
    assert info["unstable_episodes"] == 3, log.read_text()[-3000:]
    assert info["n_episodes"] == 3 and info["pc_success"] == 0.0
    assert "--eval.batch_size=1" in log.read_text().splitlines()[0]


@pytest.mark.slow
def test_a_policy_trained_under_autocast_is_evaluated_in_float32(tmp_path, lift_dataset, tiny_graphddpm_flags):
    """lerobot-eval autocasts inference when the checkpoint says ``use_amp``; the job's evaluation overrides it."""
    checkpoint = _one_step_checkpoint(tmp_path, lift_dataset, ["--policy.use_amp=true", *tiny_graphddpm_flags])
    assert json.loads((checkpoint / "config.json").read_text())["use_amp"] is True

    log = tmp_path / "eval.log"
    evaluate_policy(checkpoint, "Lift", tmp_path / "eval", log, episodes=1, batch_size=1, seed=0, episode_length=2)
    # lerobot-eval logs the config it runs with; the policy's is the only one with a use_amp field
    assert re.findall(r"'use_amp': (\w+)", log.read_text()) == ["False"], log.read_text()[-3000:]
