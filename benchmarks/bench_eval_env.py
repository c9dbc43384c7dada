"""Eval throughput of the ``robosuite`` env type: episodes per minute through LeRobot's own eval loop.

Runs ``lerobot.scripts.lerobot_eval.eval_policy_all`` (what ``lerobot-eval`` runs) twice on the same seeds,
once without video frames and once rendering every episode (``lerobot-eval`` renders the first 10), and
prints one JSON line per run. A policy that never succeeds (e.g. a 2-step checkpoint) gives the worst case:
every episode runs the full ``episode_length``.

    python benchmarks/bench_eval_env.py --policy-path CKPT/pretrained_model [--task T] [--episodes 6]
        [--batch-size 2] [--sync] [--episode-length N]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy-path", required=True, help="a checkpoint's pretrained_model directory")
    parser.add_argument("--task", default=None, help="default: the task the checkpoint was trained on")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=2, help="envs per vector env")
    parser.add_argument("--sync", action="store_true", help="SyncVectorEnv instead of async (forkserver) workers")
    parser.add_argument("--episode-length", type=int, default=None, help="default: the task's rollout horizon")
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    if args.episodes < 1 or args.episodes % args.batch_size:
        # lerobot's eval loop runs whole batches: any other count would time episodes it does not report
        parser.error(f"--episodes ({args.episodes}) must be a positive multiple of --batch-size ({args.batch_size})")

    import torch

    torch.set_num_threads(args.torch_threads)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs import make_env, make_env_pre_post_processors
    from lerobot.policies import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy_all

    import lerobot_graphdiff  # noqa: F401  (registers the env and policy types)
    from lerobot_graphdiff.envs.configuration_robosuite import RobosuiteEnvConfig

    policy_cfg = PreTrainedConfig.from_pretrained(args.policy_path)
    trained_on = (getattr(policy_cfg, "graph_topology", None) or {}).get("task")
    if args.task and trained_on and args.task != trained_on:
        parser.error(f"--task {args.task}: {args.policy_path} was trained on {trained_on}")
    task = args.task or trained_on or "Lift"
    env_cfg = RobosuiteEnvConfig(task=task, episode_length=args.episode_length)
    policy_cfg.pretrained_path, policy_cfg.device = args.policy_path, "cpu"
    policy = make_policy(policy_cfg, env_cfg=env_cfg).eval()
    pre, post = make_pre_post_processors(
        policy_cfg, pretrained_path=args.policy_path, preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    env_pre, env_post = make_env_pre_post_processors(env_cfg, policy_cfg)
    with tempfile.TemporaryDirectory() as videos_dir:
        for video in (False, True):
            envs = make_env(env_cfg, n_envs=args.batch_size, use_async_envs=not args.sync)
            start = time.perf_counter()
            with torch.no_grad():
                info = eval_policy_all(
                    envs,
                    policy,
                    env_pre,
                    env_post,
                    pre,
                    post,
                    args.episodes,
                    max_episodes_rendered=args.episodes if video else 0,
                    videos_dir=Path(videos_dir) if video else None,
                    start_seed=1000,
                )
            seconds = time.perf_counter() - start
            result = {
                "task": task,
                "episode_length": env_cfg.episode_length,
                "video": video,
                "batch_size": args.batch_size,
                "async": not args.sync,
                "episodes": args.episodes,
                "seconds": round(seconds, 1),
                "episodes_per_minute": round(60 * args.episodes / seconds, 2),
                "pc_success": info["overall"]["pc_success"],
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
            print(json.dumps(result), flush=True)


if __name__ == "__main__":  # forkserver workers re-import this module
    main()
