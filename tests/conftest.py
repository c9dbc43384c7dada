"""Shared fixtures: one small real pipeline run (scripted Lift demos -> graphdiff-convert), made once per session."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
if "PYTEST_XDIST_WORKER" in os.environ:
    # `make test` runs one worker per core: a thread each (inherited by the CLIs the tests start) keeps N workers'
    # OpenMP pools from oversubscribing N cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")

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
# Generation seeds whose first attempts the scripted experts succeed in, for tests that generate a demo or two:
# seed 0's first two TwoArmTransport attempts fail, each after the episode's 700 steps (~40 s of a test's time).
FAST_DEMO_SEEDS = {"Lift": 0, "NutAssemblySquare": 0, "TwoArmTransport": 1}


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
def fast_demo_seed():
    """function(task) -> a generation seed whose first attempts succeed (:data:`FAST_DEMO_SEEDS`)."""
    return FAST_DEMO_SEEDS.__getitem__


@pytest.fixture(scope="session")
def tiny_graphddpm_flags() -> list[str]:
    return list(TINY_POLICY_FLAGS["graphddpm"])


@pytest.fixture(scope="session")
def tiny_policy_flags() -> dict[str, list[str]]:
    """policy type -> the CLI flags of its smallest model."""
    return {name: list(flags) for name, flags in TINY_POLICY_FLAGS.items()}


def _check_quick_job(stdout: str, out: Path, policy: str, bin_dir: Path, task: str = "Lift") -> None:
    """What a finished ``graphdiff-main --quick --policy <policy> --task <task> --output-dir <out>`` run (by the
    interpreter in ``bin_dir``) must have printed and written."""
    import re
    import shlex

    from lerobot_graphdiff.pipelines.stage_runner import COMMAND_MODULES
    from lerobot_graphdiff.sim.progress import task_milestones

    summary = stdout.split("== graphdiff-main summary ==")[-1]
    assert re.search(rf"task\s+{task} \(quick smoke test\)", summary), summary
    for objects in ("randomised", "fixed"):
        rate = re.search(rf"success rate\s+([\d.]+) % over 2 episodes, {objects} objects", summary)
        assert rate and 0.0 <= float(rate.group(1)) <= 100.0, summary
        assert re.search(rf"[0-2] of 2 \({objects}\)", summary)
        assert (out / "eval" / objects / "eval_info.json").is_file()
        assert list((out / "eval" / objects / "videos").rglob("*.mp4"))
    assert "--env.hard_reset=true" in (out / "logs" / "eval_randomised.log").read_text().splitlines()[0]
    assert "--env.hard_reset=false" in (out / "logs" / "eval_fixed.log").read_text().splitlines()[0]
    names = [milestone.name for milestone in task_milestones(task)]
    for objects in ("randomised", "fixed"):
        line = re.search(rf"milestones reached\s+(.*) \({objects} objects\)", summary)
        assert line and re.findall(r"(\w+) (?:0|50|100) %", line.group(1)) == names, summary
    assert re.search(r"inference latency\s+[\d.]+ ms per action chunk", summary)
    checkpoint = out / "train" / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file()
    assert json.loads((checkpoint / "config.json").read_text())["type"] == policy
    for objects in ("randomised", "fixed"):
        assert f"--env.task={task}" in (out / "logs" / f"eval_{objects}.log").read_text().splitlines()[0]
    # The console names stages and logs, not commands; the logs start with the exact commands.
    assert "$ " not in stdout and "--dataset.episodes" not in stdout
    for name, program in (("train.log", "graphdiff-train"), ("eval_randomised.log", "lerobot-eval")):
        command = (out / "logs" / name).read_text().splitlines()[0]
        interpreter, *run_module = shlex.split(command[2:])[:3]
        assert command.startswith("$ ") and run_module == ["-m", COMMAND_MODULES[program]], command
        assert Path(interpreter).parent == bin_dir, command  # the job's own interpreter


@pytest.fixture(scope="session")
def check_quick_job():
    """:func:`_check_quick_job`: the checks of a finished ``graphdiff-main --quick`` run."""
    return _check_quick_job


@pytest.fixture(scope="session")
def tiny_checkpoint(lift_dataset, tmp_path_factory, tiny_graphddpm_flags) -> Path:
    """A GraphDDPM checkpoint trained 2 steps by the real ``lerobot-train`` on the train episodes of lift_dataset."""
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    out = tmp_path_factory.mktemp("tiny_train")
    train = episodes_in_mask(lift_dataset.root, "train")
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=graphddpm",
        f"--dataset.repo_id={lift_dataset.repo_id}",
        f"--dataset.root={lift_dataset.root}",
        f"--dataset.episodes={json.dumps(train)}",
        *tiny_graphddpm_flags,
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=2",
        f"--output_dir={out / 'run'}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return out / "run" / "checkpoints" / "000002" / "pretrained_model"
