"""End to end through LeRobot's CLIs: `lerobot-train` (with in-training env eval) and `lerobot-eval` on
`--env.type=robosuite`, for a tiny built-in `diffusion` policy, a tiny `graphddpm` and a tiny `argg`."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
ENV_ARGS = ["--env.type=robosuite", "--env.task=Lift", "--env.episode_length=30"]
# Tiny networks, few denoising steps: the point is the plumbing, not the policy.
POLICY_ARGS = {
    "diffusion": [
        "--policy.down_dims=[32,64]",
        "--policy.diffusion_step_embed_dim=32",
        "--policy.n_obs_steps=2",
        "--policy.horizon=16",
        "--policy.n_action_steps=8",
        "--policy.num_inference_steps=5",
    ],
    "graphddpm": [
        "--policy.hidden_dim=32",
        "--policy.encoder_layers=1",
        "--policy.denoiser_layers=1",
        "--policy.num_inference_steps=5",
    ],
    "argg": [
        "--policy.hidden_dim=32",
        "--policy.encoder_layers=1",
        "--policy.generator_layers=1",
        "--policy.head=diffusion",
        "--policy.num_inference_steps=3",
    ],
}


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{' '.join(args[:2])} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture(scope="module", params=sorted(POLICY_ARGS))
def checkpoint(request, lift_dataset, tmp_path_factory) -> Path:
    """A 2-step checkpoint of one policy type, trained once per module; diffusion also runs the env eval."""
    policy_type = request.param
    out = tmp_path_factory.mktemp(f"train_{policy_type}")
    in_training_eval = policy_type == "diffusion"
    eval_args = (
        ENV_ARGS + ["--env_eval_freq=2", "--eval.n_episodes=1", "--eval.batch_size=1"] if in_training_eval else []
    )
    _run(
        [
            str(BIN / "lerobot-train"),
            f"--policy.type={policy_type}",
            *POLICY_ARGS[policy_type],
            f"--dataset.root={lift_dataset.root}",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--num_workers=0",
            "--batch_size=4",
            "--steps=2",
            "--save_freq=2",
            "--wandb.enable=false",
            f"--output_dir={out / 'run'}",
            *eval_args,
        ],
        cwd=out,
    )
    if in_training_eval:
        assert (out / "run/eval/videos_step_000002/Lift_0/eval_episode_0.mp4").stat().st_size > 0
    pretrained = out / "run/checkpoints/000002/pretrained_model"
    assert json.loads((pretrained / "config.json").read_text())["type"] == policy_type
    return pretrained


def test_lerobot_eval_writes_eval_info_and_videos(checkpoint, tmp_path):
    """diffusion runs LeRobot's default async (forkserver) vector env, graphddpm the sync one."""
    out = tmp_path / "eval"
    use_async = json.loads((checkpoint / "config.json").read_text())["type"] == "diffusion"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            *ENV_ARGS,
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            f"--eval.use_async_envs={str(use_async).lower()}",
            "--policy.device=cpu",
            f"--output_dir={out}",
        ],
        cwd=tmp_path,
    )
    info = json.loads((out / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 2 and 0.0 <= overall["pc_success"] <= 100.0
    assert [t["task_group"] for t in info["per_task"]] == ["Lift"]
    assert len(info["per_task"][0]["metrics"]["successes"]) == 2
    videos = sorted((out / "videos/Lift_0").glob("eval_episode_*.mp4"))
    assert [v.name for v in videos] == ["eval_episode_0.mp4", "eval_episode_1.mp4"]
    assert all(v.stat().st_size > 0 for v in videos)
