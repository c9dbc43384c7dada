"""Shared fixtures: one small real pipeline run (scripted Lift demos -> graphdiff-convert), made once per session."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

LIFT_DEMOS = 6  # 5 train + 1 valid with the 90/10 split

# The smallest policies the CLI tests train (lerobot-train / graphdiff-train flags), by policy type.
TINY_POLICY_FLAGS = {
    "graphddpm": (
        "--policy.hidden_dim=32",
        "--policy.encoder_layers=1",
        "--policy.denoiser_layers=1",
        "--policy.num_train_timesteps=10",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
    ),
    "argg": (
        "--policy.hidden_dim=32",
        "--policy.encoder_layers=1",
        "--policy.generator_layers=1",
        "--policy.num_train_timesteps=10",
        "--policy.num_inference_steps=4",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
    ),
}
GRAPH_POLICIES = tuple(TINY_POLICY_FLAGS)


@dataclass(frozen=True)
class ConvertedDataset:
    """A LeRobotDataset written by graphdiff-convert, and the robomimic file it came from."""

    root: Path
    repo_id: str
    source: Path


@pytest.fixture(scope="session")
def lift_demo_file(tmp_path_factory) -> Path:
    from conversion.demos.generate_demos import generate_demos

    path = tmp_path_factory.mktemp("demos") / "lift_ph.hdf5"
    generate_demos("Lift", LIFT_DEMOS, path, seed=0, progress=False)
    return path


@pytest.fixture(scope="session")
def lift_dataset(tmp_path_factory, lift_demo_file) -> ConvertedDataset:
    from conversion.to_lerobot.convert import convert_robomimic_file

    root = tmp_path_factory.mktemp("datasets") / "lift"
    report = convert_robomimic_file(lift_demo_file, root, repo_id="local/lift_test", progress=False)
    return ConvertedDataset(root=Path(report.output), repo_id=report.repo_id, source=lift_demo_file)


@pytest.fixture(scope="session")
def tiny_graphddpm_flags() -> list[str]:
    return list(TINY_POLICY_FLAGS["graphddpm"])


@pytest.fixture(scope="session")
def tiny_policy_flags() -> dict[str, list[str]]:
    """policy type -> the CLI flags of its smallest model."""
    return {name: list(flags) for name, flags in TINY_POLICY_FLAGS.items()}
