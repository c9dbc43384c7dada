"""Loading a saved LeRobot policy checkpoint (this project's policy types or LeRobot's own)."""

from __future__ import annotations

import dataclasses
from pathlib import Path


def load_policy(checkpoint: str | Path, device: str = "cpu", overrides: dict | None = None):
    """(policy, preprocessor, postprocessor) of a saved LeRobot checkpoint (a ``pretrained_model`` directory).

    The policy is in eval mode on ``device``, where the preprocessor also puts its batches. ``overrides`` set
    config fields before the policy is built (e.g. ``{"noise_scheduler_type": "DDIM", "num_inference_steps":
    10}`` for another sampler), validated as the config's own fields: an unknown field or a bad value raises
    ``ValueError``.
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_graphdiff  # noqa: F401  registers this project's policy types

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    unknown = sorted(set(overrides or {}) - {field.name for field in dataclasses.fields(cfg)})
    if unknown:
        raise ValueError(f"{checkpoint}: {type(cfg).__name__} has no field {', '.join(unknown)}")
    # replace() runs __post_init__ again, so the overrides are validated as the saved fields were.
    cfg = dataclasses.replace(cfg, **{**(overrides or {}), "device": device})
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint, config=cfg).to(device).eval()
    processor_overrides = {"device_processor": {"device": device}}
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=str(checkpoint), preprocessor_overrides=processor_overrides
    )
    return policy, pre, post
