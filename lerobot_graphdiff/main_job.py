"""``graphdiff-main``: the whole pipeline in one command, from nothing to a measured success rate.

scripted Lift demos (robomimic layout) -> ``graphdiff-convert --verify`` -> ``lerobot-train
--policy.type=graphddpm`` -> ``lerobot-eval --env.type=robosuite``, then a summary: success rate, inference
latency per action chunk, where the dataset, checkpoint and videos are. ``--quick`` shrinks every stage to a
smoke test (what the test suite runs); its success rate means nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "configs" / "graphddpm_lift.json"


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


FULL = JobSize(
    num_demos=100, train_steps=6000, batch_size=64, eval_episodes=50, eval_batch_size=10, episode_length=None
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


def _cli(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _run(cmd: list[str], log: Path) -> None:
    """Run a stage, teeing its output to a log file; a failure stops the job with the log's tail."""
    print(f"$ {' '.join(cmd)}", flush=True)
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
        assert proc.stdout is not None
        for line in proc.stdout:
            out.write(line)
            if _worth_showing(line):
                print("  " + line.rstrip()[:200], flush=True)
        proc.wait()
    if proc.returncode != 0:
        tail = log.read_text().splitlines()[-30:]
        raise SystemExit(f"stage failed ({proc.returncode}): {' '.join(cmd[:2])}; log {log}\n" + "\n".join(tail))


def _worth_showing(line: str) -> bool:
    # lerobot's train log lines ("step:", "loss:"), eval progress and our own summaries; not library noise
    keys = ("step:", "loss:", "Stepping through eval", "pc_success", "Wrote", "verify:", "throughput:", "End of")
    return any(k in line for k in keys)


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
    out = args.output_dir.resolve()
    if out.exists():
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True)
    start = time.perf_counter()

    from conversion.convert import convert_robomimic_file
    from conversion.generate_demos import generate_demos

    print(f"[1/4] {num_demos} scripted {args.task} demos", flush=True)
    demo_file = out / "demos" / f"{args.task.lower()}_ph.hdf5"
    gen = generate_demos(args.task, num_demos, demo_file, seed=0)
    print("  " + gen.summary().replace("\n", "\n  "), flush=True)

    print("[2/4] converting to a LeRobotDataset (with open-loop verification)", flush=True)
    dataset_root = out / "dataset"
    repo_id = f"local/{args.task.lower()}"
    conv = convert_robomimic_file(demo_file, dataset_root, repo_id=repo_id, verify=True)
    print(
        f"  {conv.num_episodes} episodes, {conv.num_frames} frames at {dataset_root}; "
        f"open-loop replay {100 * conv.verify['success_rate']:.0f} % success",
        flush=True,
    )

    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    train_episodes = episodes_in_mask(dataset_root, "train")  # the valid demos stay held out for metrics
    print(f"[3/4] training GraphDDPM for {steps} steps (log: {out / 'logs' / 'train.log'})", flush=True)
    train_dir = out / "train"
    _run(
        [
            _cli("lerobot-train"),
            f"--config_path={args.config}",
            f"--dataset.repo_id={repo_id}",
            f"--dataset.root={dataset_root}",
            f"--dataset.episodes={json.dumps(train_episodes)}",
            f"--output_dir={train_dir}",
            f"--steps={steps}",
            f"--batch_size={size.batch_size}",
            f"--save_freq={steps}",
            f"--log_freq={max(1, steps // 20)}",
            *size.policy_overrides,
        ],
        out / "logs" / "train.log",
    )
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"

    print(f"[4/4] evaluating {episodes} episodes in simulation (log: {out / 'logs' / 'eval.log'})", flush=True)
    eval_dir = out / "eval"
    eval_cmd = [
        _cli("lerobot-eval"),
        f"--policy.path={checkpoint}",
        "--env.type=robosuite",
        f"--env.task={args.task}",
        f"--eval.n_episodes={episodes}",
        f"--eval.batch_size={min(size.eval_batch_size, episodes)}",
        "--eval.use_async_envs=false",
        f"--seed={args.seed}",
        "--policy.device=cpu",
        f"--output_dir={eval_dir}",
        *EVAL_POLICY_OVERRIDES,
    ]
    if size.episode_length:
        eval_cmd.append(f"--env.episode_length={size.episode_length}")
    _run(eval_cmd, out / "logs" / "eval.log")
    info = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
    latency = _chunk_latency_ms(checkpoint)

    print("\n== graphdiff-main summary ==")
    print(f"task                 {args.task} ({'quick smoke test' if args.quick else 'full run'})")
    print(f"demos                {demo_file} ({gen.num_demos} demos, expert success {100 * gen.success_rate:.0f} %)")
    print(f"dataset              {dataset_root}")
    print(f"checkpoint           {checkpoint}")
    print(f"success rate         {info['pc_success']:.1f} % over {episodes} episodes (seed {args.seed})")
    print(f"inference latency    {latency:.1f} ms per action chunk (CPU, DDIM-10)")
    print(f"eval time            {info['eval_s']:.0f} s ({60 * episodes / max(info['eval_s'], 1e-9):.1f} episodes/min)")
    print(f"videos               {eval_dir / 'videos'}")
    print(f"total                {(time.perf_counter() - start) / 60:.1f} min")
    return 0


def _chunk_latency_ms(checkpoint: Path, repeats: int = 10) -> float:
    """Median wall time of one ``predict_action_chunk`` on a dataset-shaped observation, with the eval sampler."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    import lerobot_graphdiff  # noqa: F401  registers the policy types

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    for key, value in EVAL_SAMPLER.items():
        setattr(cfg, key, value)
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint, config=cfg).eval()
    batch = {key: torch.zeros(1, cfg.n_obs_steps, *feature.shape) for key, feature in cfg.input_features.items()}
    times = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            policy.predict_action_chunk(batch)
            times.append(time.perf_counter() - t0)
    return 1000 * sorted(times[1:])[len(times[1:]) // 2]


if __name__ == "__main__":
    sys.exit(main())
