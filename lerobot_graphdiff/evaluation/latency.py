"""Inference latency of one action chunk: the one measurement every command and benchmark reports."""

from __future__ import annotations

import time
from pathlib import Path

import torch


def chunk_call_s(policy, observation: dict) -> float:
    """Wall seconds of one ``policy.predict_action_chunk(observation)`` (after an untimed ``policy.reset()``),
    until its result is computed: on a GPU, kernels run asynchronously, so the clock waits for them."""
    policy.reset()
    synchronize = torch.cuda.synchronize if torch.cuda.is_available() else lambda: None
    with torch.no_grad():
        synchronize()
        start = time.perf_counter()
        policy.predict_action_chunk(observation)
        synchronize()
        return time.perf_counter() - start


def chunk_latency_ms(policy, observation: dict, repeats: int = 10) -> float:
    """Median wall time (ms) of ``repeats`` :func:`chunk_call_s` calls on the preprocessed ``observation``, after
    one warm-up call that is not counted. ``policy`` should be in eval mode."""
    chunk_call_s(policy, observation)
    times = sorted(chunk_call_s(policy, observation) for _ in range(max(1, repeats)))
    return 1000 * times[len(times) // 2]


def zero_observation(config, preprocessor=None) -> dict:
    """A batch of one all-zero observation shaped like ``config``'s inputs, ``(1, n_obs_steps, *shape)`` per input
    feature, passed through ``preprocessor`` where one is given."""
    raw = {key: torch.zeros(1, config.n_obs_steps, *feature.shape) for key, feature in config.input_features.items()}
    return raw if preprocessor is None else preprocessor(raw)


def checkpoint_chunk_latency_ms(
    checkpoint: str | Path, overrides: dict | None = None, repeats: int = 10, device: str = "cpu"
) -> float:
    """:func:`chunk_latency_ms` of a saved checkpoint (loaded with config ``overrides``, e.g. its sampler) on a
    :func:`zero_observation` passed once through the checkpoint's own preprocessor (not timed)."""
    from lerobot_graphdiff.policies.loading import load_policy

    policy, preprocessor, _ = load_policy(checkpoint, device=device, overrides=overrides)
    return chunk_latency_ms(policy, zero_observation(policy.config, preprocessor), repeats)
