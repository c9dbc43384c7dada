"""End to end: `lerobot-train --policy.type=<graph policy>` (and `--config_path=configs/<policy>_lift.json`) on the
converted Lift dataset, for both graph policies."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_graphdiff.graph.features import OBS_NODE_FEATURES, OBS_NODE_POSITIONS, read_topology
from lerobot_graphdiff.training.train import GLOO_EXIT_MESSAGE

REPO_ROOT = Path(__file__).resolve().parents[2]
POLICIES = ("graphddpm", "argg")
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
TINY_ARGS = [
    "--num_workers=0",
    "--batch_size=8",
    "--steps=6",
    "--save_freq=6",
    "--log_freq=2",
    "--wandb.enable=false",
]

pytestmark = pytest.mark.slow


def _train(args: list[str], output_dir: Path) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    result = subprocess.run(
        [str(LEROBOT_TRAIN), *args, *TINY_ARGS, f"--output_dir={output_dir}"],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    return log


def _check_checkpoint(output_dir: Path, dataset_root: Path, policy_type: str = "graphddpm"):
    checkpoint = output_dir / "checkpoints" / "000006" / "pretrained_model"
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (checkpoint / name).is_file(), name
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["type"] == policy_type
    assert config["graph_topology"] == read_topology(dataset_root)
    return checkpoint


def _run_checkpoint(checkpoint: Path, dataset: LeRobotDataset) -> torch.Tensor:
    """Load without the dataset's help and act on one real frame, as lerobot-eval would."""
    policy_type = json.loads((checkpoint / "config.json").read_text())["type"]
    policy = get_policy_class(policy_type).from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    frame = dataset[0]
    observation = {k: frame[k].unsqueeze(0) for k in (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)}
    policy.reset()
    action = post(policy.select_action(pre(observation)))
    assert action.shape == (1, 8) and torch.isfinite(action).all()
    return action


@pytest.mark.parametrize("policy_type", POLICIES)
def test_lerobot_train_with_policy_type(policy_type, lift_dataset, tmp_path, tiny_policy_flags):
    log = _train(
        [
            f"--policy.type={policy_type}",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            f"--dataset.root={lift_dataset.root}",
            *tiny_policy_flags[policy_type],
        ],
        tmp_path / "run",
    )
    assert "step:6" in log
    checkpoint = _check_checkpoint(tmp_path / "run", lift_dataset.root, policy_type)
    _run_checkpoint(checkpoint, LeRobotDataset(lift_dataset.repo_id, root=lift_dataset.root))


@pytest.mark.parametrize("policy_type", POLICIES)
def test_lerobot_train_with_config_path(policy_type, lift_dataset, tmp_path, tiny_policy_flags):
    """Every policy field of configs/<policy>_lift.json reaches the checkpoint's config.json (the tiny flags aside),
    standardised positions reach the preprocessor, and the optimizer is the policy's fused preset."""
    config_path = REPO_ROOT / "configs" / f"{policy_type}_lift.json"
    shipped = json.loads(config_path.read_text())["policy"]
    assert shipped["type"] == policy_type
    flags = tiny_policy_flags[policy_type]
    _train(
        [
            f"--config_path={config_path}",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            f"--dataset.root={lift_dataset.root}",
            *flags,
        ],
        tmp_path / "run",
    )
    checkpoint = _check_checkpoint(tmp_path / "run", lift_dataset.root, policy_type)
    saved = json.loads((checkpoint / "config.json").read_text())
    overridden = {flag.split("=")[0].removeprefix("--policy.") for flag in flags}
    for key, value in shipped.items():
        if key not in overridden:
            assert saved[key] == value, f"{key}: {config_path.name} says {value!r}, config.json {saved[key]!r}"
    steps = json.loads((checkpoint / "policy_preprocessor.json").read_text())["steps"]
    graph_step = next(
        step["config"] for step in steps if step.get("class", "").endswith("GraphObservationProcessorStep")
    )
    assert shipped["standardized_positions"] and len(graph_step["node_mean"]) == 10
    train_config = json.loads((checkpoint / "train_config.json").read_text())
    assert train_config["optimizer"]["type"] == "adamw_fused"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _run_process_group(command: list[str], env: dict[str, str], timeout: float) -> tuple[int, str]:
    """Run `command` in its own process group; on a timeout kill the whole group (the launcher and its
    ranks) and fail with the tail of what it printed, so a hang says where it hung."""
    process = subprocess.Popen(
        command,
        cwd=REPO_ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        log, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        log, _ = process.communicate()
        pytest.fail(f"{command[0]} still ran after {timeout:.0f} s; its output ends with:\n{log[-4000:]}")
    return process.returncode, log


def test_accelerate_two_cpu_processes(lift_dataset, tmp_path, tiny_graphddpm_flags):
    """`accelerate launch --multi_gpu --num_processes 2` runs 2 gloo DDP processes of graphdiff-train on a CPU-only
    machine (`--cpu --num_processes 2` silently runs a single process). The rendezvous port is a free one, not
    accelerate's default 29500, which another run on the same host may hold. Through plain `lerobot_train` a run
    now and then never leaves torch's gloo teardown after the last checkpoint (lerobot_graphdiff/training/train.py)."""
    accelerate = Path(sys.executable).with_name("accelerate")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    output_dir = tmp_path / "run"
    returncode, log = _run_process_group(
        [
            str(accelerate),
            "launch",
            "--multi_gpu",
            "--num_processes",
            "2",
            "--num_machines",
            "1",
            "--main_process_port",
            str(_free_port()),
            "--mixed_precision",
            "no",
            "--dynamo_backend",
            "no",
            "-m",
            "lerobot_graphdiff.scripts.graphdiff_train",
            "--policy.type=graphddpm",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            f"--dataset.root={lift_dataset.root}",
            *tiny_graphddpm_flags,
            *TINY_ARGS,
            f"--output_dir={output_dir}",
        ],
        env,
        timeout=400,
    )
    assert returncode == 0, log[-4000:]
    assert "Effective batch size: 8 x 2 = 16" in log, log[-4000:]
    assert "End of training" in log and GLOO_EXIT_MESSAGE in log, log[-4000:]
    _check_checkpoint(output_dir, lift_dataset.root)
    assert (output_dir / "checkpoints" / "last").resolve().name == "000006"
