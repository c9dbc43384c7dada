"""Does ``compile_model=true`` (torch.compile) make a policy's training step cheaper here? An interleaved A/B.

The policy section of a shipped config (``--config``, e.g. configs/argg_nutassemblysquare.json) is built twice
through LeRobot's factories, eager and compiled, from the same seed; both train on the same pre-processed batches
(forward + backward + optimizer + ``update()``, under bfloat16 autocast when the config has ``use_amp``), after an
untimed warm-up that holds the compilation. Then blocks of those batches alternate between the two (ABBA), so a drift
of the machine's speed hits both alike. Printed: seconds per step of each block, the medians, and their ratio.

    python benchmarks/bench_compile.py --dataset-root DIR --repo-id local/nutassemblysquare \\
        --config configs/argg_nutassemblysquare.json [--episodes 4] [--reps 8] [--threads 2]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors

import lerobot_graphdiff  # noqa: F401  (registers the graph policies)


def load_config(path: Path):
    """The policy section of a train config file as a CPU policy config (no hub)."""
    fields = json.loads(path.read_text())["policy"]
    config_class = get_policy_class(fields.pop("type")).config_class
    return config_class(**{**fields, "device": "cpu", "push_to_hub": False})


def training_step(config, meta: LeRobotDatasetMetadata):
    """A function(batch) -> loss doing one training step of a freshly built policy (seed 0)."""
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    policy.train()
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if config.use_amp else contextlib.nullcontext()

    def step(batch) -> float:
        with autocast:
            loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
        return loss.item()

    return step


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset-root", required=True)
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--config", type=Path, required=True, help="a train config with a policy section")
    parser.add_argument("--episodes", type=int, default=4, help="the dataset's first N episodes")
    parser.add_argument("--batches", type=int, default=8, help="batches per timed block")
    parser.add_argument("--reps", type=int, default=8, help="timed blocks of each variant, alternated")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    config = load_config(args.config)
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.dataset_root)
    variants = {"eager": replace(config, compile_model=False), "compiled": replace(config, compile_model=True)}
    steps = {name: training_step(variant, meta) for name, variant in variants.items()}  # fills their features
    dataset = LeRobotDataset(
        args.repo_id,
        root=args.dataset_root,
        episodes=list(range(args.episodes)),
        delta_timestamps=resolve_delta_timestamps(config, meta),
    )
    pre, _ = make_pre_post_processors(variants["eager"], dataset_stats=meta.stats)
    loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=True, drop_last=True)
    batches = [pre(batch) for _, batch in zip(range(args.batches), loader)]
    if len(batches) < args.batches:
        raise SystemExit(f"{args.episodes} episodes give only {len(batches)} full batches: raise --episodes")

    for name, step in steps.items():
        start = time.perf_counter()
        for batch in batches[:3]:
            step(batch)
        print(f"{name}: 3 warm-up steps (compilation included) in {time.perf_counter() - start:.1f} s")
    times = {name: [] for name in variants}
    for rep in range(args.reps):
        order = list(steps.items()) if rep % 2 == 0 else list(steps.items())[::-1]  # ABBA: no first-mover bias
        for name, step in order:
            start = time.perf_counter()
            for batch in batches:
                step(batch)
            times[name].append((time.perf_counter() - start) / len(batches))
    for name, values in times.items():
        print(f"{name:<9} s/step {[round(v, 3) for v in values]} median {statistics.median(values):.3f}")
    ratio = statistics.median(times["eager"]) / statistics.median(times["compiled"])
    print(f"compiled step {ratio:.2f}x the eager one's speed ({args.config.name}, {args.threads} threads)")


if __name__ == "__main__":
    main()
