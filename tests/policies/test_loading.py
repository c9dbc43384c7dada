"""load_policy on a checkpoint written by the real lerobot-train: overrides are applied and validated."""

import pytest

from lerobot_graphdiff.policies.loading import load_policy


@pytest.mark.slow
def test_overrides_are_applied_and_validated(tiny_checkpoint):
    policy, _, _ = load_policy(tiny_checkpoint, overrides={"noise_scheduler_type": "DDIM", "num_inference_steps": 2})
    assert policy.config.num_inference_steps == 2 and not policy.training
    with pytest.raises(ValueError, match="noise_scheduler_type"):
        load_policy(tiny_checkpoint, overrides={"noise_scheduler_type": "ddpm"})
    with pytest.raises(ValueError, match="n_action_steps"):
        load_policy(tiny_checkpoint, overrides={"n_action_steps": 10_000})
    with pytest.raises(ValueError, match="no field num_steps"):
        load_policy(tiny_checkpoint, overrides={"num_steps": 2})
