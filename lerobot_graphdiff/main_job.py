"""``graphdiff-main``: the whole pipeline in one command, from nothing to a measured success rate.

scripted Lift demos (robomimic layout) -> ``graphdiff-convert --verify`` -> ``graphdiff-train`` (LeRobot's
train loop with the dataset items cached in memory) -> ``lerobot-eval --env.type=robosuite``, then a summary: success rate, inference
latency per action chunk, where the dataset, checkpoint and videos are. ``--quick`` shrinks every stage to a
smoke test (what the test suite runs); its success rate means nothing.

The stages are functions (:func:`prepare_data`, :func:`train_policy`, :func:`evaluate_policy`,
:func:`chunk_latency_ms`) that ``graphdiff-compare`` reuses for other policies.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from conversion.convert import ConversionReport
    from conversion.generate_demos import GenerationReport

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "configs" / "graphddpm_lift.json"

# The sampler every evaluation and latency figure uses (policies train with DDPM-100): same for every policy.
EVAL_SAMPLER = {"noise_scheduler_type": "DDIM", "num_inference_steps": 10}
EVAL_POLICY_OVERRIDES = tuple(f"--policy.{key}={value}" for key, value in EVAL_SAMPLER.items())


@dataclass(frozen=True)
class JobSize:
    """How big each stage is."""

    num_demos: int
    train_steps: int
    batch_size: int
    eval_episodes: int
    eval_batch_size: int
    episode_length: int | None  # None: the env's default (robomimic's rollout horizon)
    policy_overrides: tuple[str, ...] = ()


# configs/graphddpm_lift.json (hidden 128) trains at ~0.09-0.11 s per step on 2 cores with cached items. Measured on
# Lift (these demos, 50 episodes): 76 % after 10000 steps, 90 % after 14000, 98 % after 20000. 20000 steps take
# ~35 minutes and the whole job ~43: over the 30 minutes a first run should take, but shorter runs do not solve
# the task.
FULL = JobSize(
    num_demos=200,
    train_steps=20000,
    batch_size=64,
    eval_episodes=50,
    eval_batch_size=10,
    episode_length=None,
    policy_overrides=(),
)
QUICK = JobSize(
    num_demos=4,
    train_steps=4,
    batch_size=8,
    eval_episodes=2,
    eval_batch_size=2,
    episode_length=20,
    policy_overrides=("--policy.hidden_dim=32", "--policy.num_inference_steps=4"),
)


@dataclass(frozen=True)
class PreparedData:
    """A converted dataset ready for lerobot-train, and the reports of the stages that made it."""

    task: str
    demo_file: Path
    dataset_root: Path
    repo_id: str
    train_episodes: list[int]  # robomimic's mask/train; the mask/valid episodes stay held out
    generation: GenerationReport
    conversion: ConversionReport


def cli(name: str) -> str:
    """Path of a console script installed next to this interpreter (lerobot-train, lerobot-eval, ...)."""
    return str(Path(sys.executable).parent / name)


def run_stage(cmd: list[str], log: Path, on_line: Callable[[str], None] | None = None) -> None:
    """Run a stage, teeing its output to a log file; a failure stops the job with the log's tail.

    ``on_line`` is called with every output line after it has been written (and flushed) to ``log``.
    """
    print(f"$ {' '.join(cmd)}", flush=True)
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
        assert proc.stdout is not None
        for line in proc.stdout:
            out.write(line)
            if _worth_showing(line):
                print("  " + line.rstrip()[:200], flush=True)
            if on_line is not None:
                out.flush()
                on_line(line)
        proc.wait()
    if proc.returncode != 0:
        tail = log.read_text().splitlines()[-30:]
        raise SystemExit(f"stage failed ({proc.returncode}): {' '.join(cmd[:2])}; log {log}\n" + "\n".join(tail))


def _worth_showing(line: str) -> bool:
    # lerobot's train log lines ("step:", "loss:"), eval progress and our own summaries; not library noise
    keys = ("step:", "loss:", "Stepping through eval", "pc_success", "Wrote", "verify:", "throughput:", "End of")
    return any(k in line for k in keys)


def generate_demo_file(task: str, num_demos: int, out: Path) -> GenerationReport:
    """``num_demos`` scripted demos (seed 0) in robomimic's layout at ``out/demos/<task>_ph.hdf5``."""
    from conversion.generate_demos import generate_demos

    return generate_demos(task, num_demos, out / "demos" / f"{task.lower()}_ph.hdf5", seed=0)


def convert_demos(generation: GenerationReport, out: Path) -> PreparedData:
    """Convert the demo file (with open-loop verification) into a LeRobotDataset at ``out/dataset``."""
    from conversion.convert import convert_robomimic_file
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    dataset_root = out / "dataset"
    repo_id = f"local/{generation.task.lower()}"
    conversion = convert_robomimic_file(generation.output, dataset_root, repo_id=repo_id, verify=True)
    return PreparedData(
        task=generation.task,
        demo_file=Path(generation.output),
        dataset_root=dataset_root,
        repo_id=repo_id,
        train_episodes=episodes_in_mask(dataset_root, "train"),
        generation=generation,
        conversion=conversion,
    )


def prepare_data(task: str, num_demos: int, out: Path, num_stages: int = 4) -> PreparedData:
    """Both data stages, printing what each produced as stages 1 and 2 of ``num_stages``."""
    print(f"[1/{num_stages}] {num_demos} scripted {task} demos", flush=True)
    generation = generate_demo_file(task, num_demos, out)
    print("  " + generation.summary().replace("\n", "\n  "), flush=True)
    print(f"[2/{num_stages}] converting to a LeRobotDataset (with open-loop verification)", flush=True)
    data = convert_demos(generation, out)
    conv = data.conversion
    print(
        f"  {conv.num_episodes} episodes, {conv.num_frames} frames at {data.dataset_root}; "
        f"open-loop replay {100 * conv.verify['success_rate']:.0f} % success",
        flush=True,
    )
    return data


def train_policy(
    data: PreparedData,
    train_dir: Path,
    log: Path,
    *,
    steps: int,
    batch_size: int,
    policy_args: Sequence[str],
    save_freq: int | None = None,
    log_freq: int | None = None,
    on_line: Callable[[str], None] | None = None,
) -> Path:
    """``graphdiff-train`` (= ``lerobot-train`` with cached items) on the train split of ``data``; returns the last
    checkpoint's ``pretrained_model``.

    ``policy_args`` choose the policy (``--config_path=...`` or ``--policy.type=...`` and its flags).
    ``save_freq`` defaults to ``steps`` (one checkpoint), ``log_freq`` to ``steps // 20``. Items come from
    memory, so no loader workers are needed (``--num_workers=0``, unless ``policy_args`` say otherwise).
    """
    run_stage(
        [
            cli("graphdiff-train"),
            "--num_workers=0",
            *policy_args,
            f"--dataset.repo_id={data.repo_id}",
            f"--dataset.root={data.dataset_root}",
            f"--dataset.episodes={json.dumps(data.train_episodes)}",
            f"--output_dir={train_dir}",
            f"--steps={steps}",
            f"--batch_size={batch_size}",
            f"--save_freq={save_freq or steps}",
            f"--log_freq={log_freq or max(1, steps // 20)}",
        ],
        log,
        on_line=on_line,
    )
    return train_dir / "checkpoints" / "last" / "pretrained_model"


def evaluate_policy(
    checkpoint: Path,
    task: str,
    eval_dir: Path,
    log: Path,
    *,
    episodes: int,
    batch_size: int,
    seed: int,
    episode_length: int | None = None,
) -> dict:
    """``lerobot-eval`` of ``checkpoint`` in the robosuite env with :data:`EVAL_SAMPLER`; returns
    ``eval_info.json``'s ``overall`` entry (``pc_success``, ``eval_s``, ...). Videos go to ``eval_dir/videos``."""
    cmd = [
        cli("lerobot-eval"),
        f"--policy.path={checkpoint}",
        "--env.type=robosuite",
        f"--env.task={task}",
        f"--eval.n_episodes={episodes}",
        f"--eval.batch_size={min(batch_size, episodes)}",
        "--eval.use_async_envs=false",
        f"--seed={seed}",
        "--policy.device=cpu",
        f"--output_dir={eval_dir}",
        *EVAL_POLICY_OVERRIDES,
    ]
    if episode_length:
        cmd.append(f"--env.episode_length={episode_length}")
    run_stage(cmd, log)
    return json.loads((eval_dir / "eval_info.json").read_text())["overall"]


def chunk_latency_ms(checkpoint: Path, repeats: int = 10) -> float:
    """Median wall time of one ``predict_action_chunk`` on a zero observation shaped like the policy's inputs
    (passed once through the checkpoint's own preprocessor, which is not timed), with :data:`EVAL_SAMPLER`, for
    any LeRobot policy checkpoint (the first, warm-up call is not counted)."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_graphdiff  # noqa: F401  registers the policy types

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    for key, value in EVAL_SAMPLER.items():
        setattr(cfg, key, value)
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint, config=cfg).eval()
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    raw = {key: torch.zeros(1, cfg.n_obs_steps, *feature.shape) for key, feature in cfg.input_features.items()}
    batch = preprocessor(raw)
    times = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            policy.predict_action_chunk(batch)
            times.append(time.perf_counter() - t0)
    return 1000 * sorted(times[1:])[len(times[1:]) // 2]


def fresh_output_dir(path: Path) -> Path:
    """``path`` resolved, emptied, with a ``logs`` folder."""
    out = path.resolve()
    if out.exists():
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="graphdiff-main", description=__doc__.split("\n\n")[0])
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/main"))
    parser.add_argument("--task", default="Lift")
    parser.add_argument("--quick", action="store_true", help="tiny smoke-test sizes (seconds, not minutes)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="lerobot-train JSON config")
    parser.add_argument("--train-steps", type=int, default=None)
    parser.add_argument("--num-demos", type=int, default=None)
    parser.add_argument("--eval-episodes", type=int, default=None)
    parser.add_argument("--seed", type=int, default=1000, help="eval seed (demos use seed 0)")
    args = parser.parse_args(argv)
    size = QUICK if args.quick else FULL
    num_demos = args.num_demos or size.num_demos
    steps = args.train_steps or size.train_steps
    episodes = args.eval_episodes or size.eval_episodes
    out = fresh_output_dir(args.output_dir)
    start = time.perf_counter()

    data = prepare_data(args.task, num_demos, out)

    print(f"[3/4] training GraphDDPM for {steps} steps (log: {out / 'logs' / 'train.log'})", flush=True)
    checkpoint = train_policy(
        data,
        out / "train",
        out / "logs" / "train.log",
        steps=steps,
        batch_size=size.batch_size,
        policy_args=[f"--config_path={args.config}", *size.policy_overrides],
    )

    print(f"[4/4] evaluating {episodes} episodes in simulation (log: {out / 'logs' / 'eval.log'})", flush=True)
    eval_dir = out / "eval"
    info = evaluate_policy(
        checkpoint,
        args.task,
        eval_dir,
        out / "logs" / "eval.log",
        episodes=episodes,
        batch_size=size.eval_batch_size,
        seed=args.seed,
        episode_length=size.episode_length,
    )
    latency = chunk_latency_ms(checkpoint)

    print("\n== graphdiff-main summary ==")
    print(f"task                 {args.task} ({'quick smoke test' if args.quick else 'full run'})")
    gen = data.generation
    print(
        f"demos                {data.demo_file} ({gen.num_demos} demos, expert success {100 * gen.success_rate:.0f} %)"
    )
    print(f"dataset              {data.dataset_root}")
    print(f"checkpoint           {checkpoint}")
    print(f"success rate         {info['pc_success']:.1f} % over {episodes} episodes (seed {args.seed})")
    print(f"inference latency    {latency:.1f} ms per action chunk (CPU, DDIM-10)")
    print(f"eval time            {info['eval_s']:.0f} s ({60 * episodes / max(info['eval_s'], 1e-9):.1f} episodes/min)")
    print(f"videos               {eval_dir / 'videos'}")
    print(f"total                {(time.perf_counter() - start) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
