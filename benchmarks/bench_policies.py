"""Benchmark the graph policies (GraphDDPM, ARGG with both heads) against LeRobot's built-in ``diffusion`` policy
on the same converted dataset, in one run.

Every policy is built through LeRobot's factories (make_policy / make_pre_post_processors) with its training
presets. The graph policies use the policy section of their shipped Lift configs (configs/graphddpm_lift.json,
configs/argg_lift.json; ``argg-diffusion`` is the latter with ``head=diffusion``). Diffusion runs state-only with
the Diffusion Policy low-dim settings (horizon 16, n_action_steps 8, n_obs_steps 2, U-Net down_dims 256-512-1024,
step embedding 256, ENV normalised).

Printed per policy: parameters; training samples/s of the model step alone (pre-loaded, pre-processed
batches: forward + backward + optimizer + ``update()``), end to end (LeRobot DataLoader + preprocessor +
step) and end to end from the items ``graphdiff-train`` holds in memory (``CachedFrameDataset``, with the seconds
its caching took); CPU
latency of one action chunk (batch 1, ``predict_action_chunk``, the median of
:func:`lerobot_graphdiff.evaluation.latency.chunk_latency_ms`) at DDIM-10 and at the policy's default; and every
policy's ratios to GraphDDPM and to diffusion. ``--compile`` adds each graph policy with ``compile_model=true``.

    python benchmarks/bench_policies.py --dataset-root DIR [--repo-id local/lift] [--policies graphddpm argg ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from diffusers.schedulers.scheduling_ddim import DDIMScheduler
from lerobot.configs import NormalizationMode
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.feature_utils import dataset_to_policy_features

import lerobot_graphdiff  # noqa: F401  (registers the graph policies)
from lerobot_graphdiff.evaluation.latency import chunk_latency_ms
from lerobot_graphdiff.graph.features import OBS_ENV_STATE, OBS_STATE
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.training.cached_dataset import CachedFrameDataset, cache_in_memory

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


@dataclass
class Result:
    name: str
    params: int
    model_samples_per_s: float
    end_to_end_samples_per_s: float
    data_s_per_batch: float
    in_memory_samples_per_s: float
    cache_s: float
    chunk_ms_ddim10: float
    chunk_ms_default: float
    default_steps: int


def diffusion_config(meta: LeRobotDatasetMetadata) -> DiffusionConfig:
    features = dataset_to_policy_features(meta.features)
    config = DiffusionConfig(
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        down_dims=(256, 512, 1024),
        diffusion_step_embed_dim=256,
        device="cpu",
        push_to_hub=False,
        normalization_mapping={
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ENV": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        },
    )
    config.input_features = {k: features[k] for k in (OBS_STATE, OBS_ENV_STATE)}  # state-only
    return config


def shipped_config(config_class, name: str, **overrides):
    """The policy section of configs/<name>_lift.json as a config object (CPU, no hub), with ``overrides``."""
    fields = json.loads((CONFIG_DIR / f"{name}_lift.json").read_text())["policy"]
    fields.pop("type")
    return config_class(**{**fields, "device": "cpu", "push_to_hub": False, **overrides})


CANDIDATES = {
    "graphddpm": lambda meta: shipped_config(GraphDDPMConfig, "graphddpm"),
    "argg": lambda meta: shipped_config(ARGGConfig, "argg"),
    "argg-diffusion": lambda meta: shipped_config(ARGGConfig, "argg", head="diffusion"),
    "diffusion": diffusion_config,
}


def use_ddim(policy, steps: int) -> None:
    """Swap the policy's inference scheduler for DDIM with ``steps`` steps (same betas)."""
    holder = policy.diffusion if hasattr(policy, "diffusion") else policy
    holder.noise_scheduler = DDIMScheduler.from_config(holder.noise_scheduler.config)
    holder.num_inference_steps = steps


def _fresh_batches(loader):
    """The loader's batches without end, each epoch loaded again (``itertools.cycle`` would replay the first epoch's
    batches from memory and leave loading out of the end-to-end figure)."""
    while True:
        yield from loader


def bench(name: str, config, meta: LeRobotDatasetMetadata, args) -> Result:
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    pre, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    episodes = list(range(args.episodes)) if args.episodes else None
    dataset = LeRobotDataset(
        meta.repo_id, root=meta.root, episodes=episodes, delta_timestamps=resolve_delta_timestamps(config, meta)
    )
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=args.batch_size, shuffle=True, num_workers=args.num_workers, drop_last=True
    )
    if len(loader) == 0:
        raise SystemExit(f"{meta.root}: {len(dataset)} frames make no batch of {args.batch_size}: use more episodes")
    batches = _fresh_batches(loader)
    params = sum(p.numel() for p in policy.get_optim_params())

    def step(batch):
        with torch.autocast("cpu", dtype=torch.bfloat16) if args.amp else contextlib.nullcontext():
            loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        if hasattr(policy, "update"):
            policy.update()

    policy.train()
    # End to end: load + preprocess + step, as lerobot-train does.
    step(pre(next(batches)))
    data_s, start = 0.0, time.perf_counter()
    for _ in range(args.steps):
        t0 = time.perf_counter()
        batch = pre(next(batches))
        data_s += time.perf_counter() - t0
        step(batch)
    end_to_end = args.steps * args.batch_size / (time.perf_counter() - start)
    # End to end from graphdiff-train's in-memory items instead of LeRobotDataset.__getitem__.
    cache_start = time.perf_counter()
    cached = cache_in_memory(dataset)
    cache_s = time.perf_counter() - cache_start
    if not isinstance(cached, CachedFrameDataset):
        raise SystemExit(
            f"{meta.root}: the dataset cannot be held in memory (cameras, or too large) as graphdiff-train does"
        )
    start = time.perf_counter()
    for _ in range(args.steps):
        step(pre(cached.batch(torch.randint(0, len(dataset), (args.batch_size,)))))
    in_memory = args.steps * args.batch_size / (time.perf_counter() - start)
    # Model step alone on pre-loaded batches.
    ready = [pre(next(batches)) for _ in range(min(args.steps, 4))]
    start = time.perf_counter()
    for i in range(args.steps):
        step(ready[i % len(ready)])
    model_rate = args.steps * args.batch_size / (time.perf_counter() - start)

    single = {k: v[:1] for k, v in ready[0].items() if k.startswith("observation.")}
    default_steps = (policy.diffusion if hasattr(policy, "diffusion") else policy).num_inference_steps
    policy.eval()
    default_ms = chunk_latency_ms(policy, single, args.chunks)
    use_ddim(policy, 10)
    ddim_ms = chunk_latency_ms(policy, single, args.chunks)
    return Result(
        name,
        params,
        model_rate,
        end_to_end,
        data_s / args.steps,
        in_memory,
        cache_s,
        ddim_ms,
        default_ms,
        default_steps,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset-root", required=True)
    parser.add_argument("--repo-id", default="local/lift")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per measurement")
    parser.add_argument("--chunks", type=int, default=5, help="timed chunks per latency measurement")
    parser.add_argument("--num-workers", type=int, default=0)
    parser.add_argument(
        "--episodes", type=int, default=None, help="only the dataset's first N episodes (all by default)"
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--policies", nargs="+", choices=list(CANDIDATES), default=list(CANDIDATES))
    parser.add_argument(
        "--amp", action="store_true", help="bfloat16 autocast for the training step (as --policy.use_amp)"
    )
    parser.add_argument(
        "--argg-loss-steps", type=int, default=None, help="also ARGG scoring N random generation steps per batch"
    )
    parser.add_argument(
        "--argg-parallel-robots",
        action="store_true",
        help="also ARGG generating the robots side by side (parallel_robots), scoring --argg-loss-steps if given; "
        "needs a two-arm dataset (TwoArmTransport): on one arm it is plain ARGG",
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help="also every graph policy above with compile_model=true (torch.compile; the first step compiles, untimed)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.dataset_root)
    configs = {name: CANDIDATES[name](meta) for name in args.policies}
    if args.argg_loss_steps:
        configs[f"argg-loss{args.argg_loss_steps}"] = shipped_config(
            ARGGConfig, "argg", loss_steps=args.argg_loss_steps
        )
    if args.argg_parallel_robots:
        name = "argg-parallel" + (f"-loss{args.argg_loss_steps}" if args.argg_loss_steps else "")
        configs[name] = shipped_config(ARGGConfig, "argg", parallel_robots=True, loss_steps=args.argg_loss_steps)
    if args.compile:
        graph = {name: config for name, config in configs.items() if isinstance(config, GraphPolicyConfig)}
        configs.update({f"{name}-compiled": replace(config, compile_model=True) for name, config in graph.items()})
    results = {name: bench(name, config, meta, args) for name, config in configs.items()}

    print(
        f"\nbatch {args.batch_size}, {args.threads} threads, num_workers {args.num_workers}, amp {args.amp}, "
        f"load average {os.getloadavg()[0]:.1f}, dataset {args.dataset_root}"
    )
    header = f"{'policy':<20} {'params':>10} {'model smp/s':>12} {'e2e smp/s':>10} {'data s/batch':>12} {'in-mem smp/s':>12} {'cache s':>8} {'DDIM-10 ms':>11} {'default ms':>14}"
    print(header)
    for r in results.values():
        print(
            f"{r.name:<20} {r.params / 1e6:>9.2f}M {r.model_samples_per_s:>12.1f} {r.end_to_end_samples_per_s:>10.1f} "
            f"{r.data_s_per_batch:>12.3f} {r.in_memory_samples_per_s:>12.1f} {r.cache_s:>8.2f} {r.chunk_ms_ddim10:>11.1f} {r.chunk_ms_default:>8.1f} (K={r.default_steps})"
        )
    for reference in ("graphddpm", "diffusion"):
        if reference not in results:
            continue
        ref = results[reference]
        for r in results.values():
            if r.name != reference:
                print(
                    f"ratios {r.name}/{reference}: model samples/s x{r.model_samples_per_s / ref.model_samples_per_s:.2f}, "
                    f"end-to-end x{r.end_to_end_samples_per_s / ref.end_to_end_samples_per_s:.2f}, "
                    f"DDIM-10 latency x{r.chunk_ms_ddim10 / ref.chunk_ms_ddim10:.2f}, "
                    f"default latency x{r.chunk_ms_default / ref.chunk_ms_default:.2f}"
                )


if __name__ == "__main__":
    main()
