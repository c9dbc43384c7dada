"""Hub round trip: `lerobot-train --policy.push_to_hub=true` uploads config, weights and processors (the
HfApi network calls are intercepted and recorded), and the upload, placed in a local Hugging Face cache, is
pulled back by repo id with HF_HUB_OFFLINE=1 through huggingface_hub's real resolution code."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[3]
REPO_ID = "graphdiff-test/graphddpm_lift"

pytestmark = pytest.mark.slow

# Runs lerobot-train's real entry point with the hub's network calls (create_repo, upload_folder, the model
# card's YAML validation) replaced by recorders.
TRAIN_WITH_INTERCEPTED_HUB = textwrap.dedent(
    """
    import shutil, sys
    from pathlib import Path
    import huggingface_hub
    from huggingface_hub.hf_api import CommitInfo, RepoUrl

    capture = Path(sys.argv[1])

    def create_repo(self, repo_id, **kwargs):
        return RepoUrl(f"https://huggingface.co/{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, **kwargs):
        shutil.copytree(folder_path, capture / repo_id, dirs_exist_ok=True)
        url = f"https://huggingface.co/{repo_id}"
        return CommitInfo(commit_url=url + "/commit/0", commit_message="", commit_description="", oid="0" * 40)

    def validate(self, repo_type=None):  # RepoCard.validate posts the card to the hub's YAML validator
        (capture / "validated_cards").mkdir(parents=True, exist_ok=True)

    huggingface_hub.HfApi.create_repo = create_repo
    huggingface_hub.HfApi.upload_folder = upload_folder
    huggingface_hub.RepoCard.validate = validate
    from lerobot.scripts.lerobot_train import main
    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
    """
)

PULL_OFFLINE = textwrap.dedent(
    """
    import sys, torch
    import lerobot_graphdiff
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_graphdiff.policies.graphddpm.modeling_graphddpm import GraphDDPMPolicy
    repo_id, dataset_repo, dataset_root = sys.argv[1:4]
    policy = GraphDDPMPolicy.from_pretrained(repo_id)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=repo_id)
    frame = LeRobotDataset(dataset_repo, root=dataset_root)[0]
    obs = {k: frame[k].unsqueeze(0) for k in ("observation.graph.node_features", "observation.graph.node_positions")}
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 8) and torch.isfinite(action).all(), action
    print("PULLED", policy.config.graph_topology["task"])
    """
)


def _populate_hf_cache(cache: Path, repo_id: str, files: Path) -> None:
    """Lay files out as huggingface_hub's cache does: models--org--name/{refs/main, snapshots/<commit>/}."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo_dir = cache / ("models--" + repo_id.replace("/", "--"))
    shutil.copytree(files, repo_dir / "snapshots" / commit)
    (repo_dir / "refs").mkdir(parents=True)
    (repo_dir / "refs" / "main").write_text(commit)


def test_push_to_hub_then_pull_offline_from_cache(lift_dataset, tmp_path):
    capture = tmp_path / "uploaded"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "HF_HOME": str(tmp_path / "hf_home")}
    train = subprocess.run(
        [
            sys.executable,
            "-c",
            TRAIN_WITH_INTERCEPTED_HUB,
            str(capture),
            "--policy.type=graphddpm",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            f"--dataset.root={lift_dataset.root}",
            "--policy.push_to_hub=true",
            f"--policy.repo_id={REPO_ID}",
            "--policy.hidden_dim=32",
            "--policy.encoder_layers=1",
            "--policy.denoiser_layers=1",
            "--policy.device=cpu",
            "--steps=2",
            "--batch_size=4",
            "--num_workers=0",
            "--save_freq=2",
            "--wandb.enable=false",
            f"--output_dir={tmp_path / 'run'}",
        ],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert train.returncode == 0, (train.stdout + train.stderr)[-4000:]
    uploaded = capture / REPO_ID
    names = {p.name for p in uploaded.iterdir()}
    for required in (
        "config.json",
        "model.safetensors",
        "train_config.json",
        "README.md",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
    ):
        assert required in names, f"{required} was not uploaded (got {sorted(names)})"
    assert any(n.startswith("policy_preprocessor_step_") and n.endswith(".safetensors") for n in names)
    assert json.loads((uploaded / "config.json").read_text())["graph_topology"]["task"] == "Lift"
    assert (capture / "validated_cards").is_dir()

    cache = tmp_path / "hf_cache"
    _populate_hf_cache(cache, REPO_ID, uploaded)
    pull_env = {**env, "HF_HUB_CACHE": str(cache), "HF_HUB_OFFLINE": "1"}
    pull = subprocess.run(
        [sys.executable, "-c", PULL_OFFLINE, REPO_ID, lift_dataset.repo_id, str(lift_dataset.root)],
        cwd=tmp_path,
        env=pull_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert pull.returncode == 0 and "PULLED Lift" in pull.stdout, (pull.stdout + pull.stderr)[-4000:]
