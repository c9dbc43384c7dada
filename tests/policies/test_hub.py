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

REPO_ROOT = Path(__file__).resolve().parents[2]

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
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    repo_id, dataset_repo, dataset_root, local_checkpoint = sys.argv[1:5]
    frame = LeRobotDataset(dataset_repo, root=dataset_root)[0]
    obs = {k: frame[k].unsqueeze(0) for k in ("observation.graph.node_features", "observation.graph.node_positions")}

    def load_and_act(path):
        policy = get_policy_class(PreTrainedConfig.from_pretrained(path).type).from_pretrained(path).eval()
        pre, post = make_pre_post_processors(policy.config, pretrained_path=path)
        torch.manual_seed(0)
        return policy, post(policy.select_action(pre(obs)))

    pulled, action = load_and_act(repo_id)
    pushed, pushed_action = load_and_act(local_checkpoint)
    assert action.shape == (1, 8) and torch.isfinite(action).all(), action
    pushed_state = pushed.state_dict()
    for name, tensor in pulled.state_dict().items():
        assert torch.equal(tensor, pushed_state[name]), name
    assert torch.equal(action, pushed_action), (action, pushed_action)
    print("PULLED", type(pulled).__name__, pulled.config.graph_topology["task"])
    """
)


def _populate_hf_cache(cache: Path, repo_id: str, files: Path) -> None:
    """Lay files out as huggingface_hub's cache does: models--org--name/{refs/main, snapshots/<commit>/}."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo_dir = cache / ("models--" + repo_id.replace("/", "--"))
    shutil.copytree(files, repo_dir / "snapshots" / commit)
    (repo_dir / "refs").mkdir(parents=True)
    (repo_dir / "refs" / "main").write_text(commit)


@pytest.mark.parametrize("policy_type", ["graphddpm", "argg"])
def test_push_to_hub_then_pull_offline_from_cache(policy_type, lift_dataset, tmp_path, tiny_policy_flags):
    """The pulled policy has the pushed one's weights and acts identically (same seed, same frame)."""
    repo_id = f"graphdiff-test/{policy_type}_lift"
    capture = tmp_path / "uploaded"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "HF_HOME": str(tmp_path / "hf_home")}
    train = subprocess.run(
        [
            sys.executable,
            "-c",
            TRAIN_WITH_INTERCEPTED_HUB,
            str(capture),
            f"--policy.type={policy_type}",
            f"--dataset.repo_id={lift_dataset.repo_id}",
            f"--dataset.root={lift_dataset.root}",
            *[flag for flag in tiny_policy_flags[policy_type] if not flag.startswith("--policy.push_to_hub")],
            "--policy.push_to_hub=true",
            f"--policy.repo_id={repo_id}",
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
    uploaded = capture / repo_id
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
    _populate_hf_cache(cache, repo_id, uploaded)
    pull_env = {**env, "HF_HUB_CACHE": str(cache), "HF_HUB_OFFLINE": "1"}
    pull = subprocess.run(
        [
            sys.executable,
            "-c",
            PULL_OFFLINE,
            repo_id,
            lift_dataset.repo_id,
            str(lift_dataset.root),
            str(tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model"),
        ],
        cwd=tmp_path,
        env=pull_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    policy_class = {"graphddpm": "GraphDDPMPolicy", "argg": "ARGGPolicy"}[policy_type]
    assert pull.returncode == 0 and f"PULLED {policy_class} Lift" in pull.stdout, (pull.stdout + pull.stderr)[-4000:]
