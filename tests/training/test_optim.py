"""The fused AdamW config: same update as LeRobot's ``adamw``, registered under its own type name."""

import draccus
import torch
from lerobot.optim.optimizers import AdamWConfig, OptimizerConfig

from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.training.optim import FusedAdamWConfig


def _steps(config: AdamWConfig, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    params = [torch.nn.Parameter(torch.randn(shape, generator=g)) for shape in ((4, 3), (3,), (2, 2, 2))]
    optimizer = config.build(params)
    for _ in range(5):
        for p in params:
            p.grad = torch.randn(p.shape, generator=g)
        optimizer.step()
    return [p.detach() for p in params]


def test_fused_adamw_matches_adamw():
    kwargs = dict(lr=1e-2, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-3)
    fused = FusedAdamWConfig(**kwargs)
    assert fused.build([torch.nn.Parameter(torch.zeros(2))]).defaults["fused"] is True
    for a, b in zip(_steps(fused), _steps(AdamWConfig(**kwargs)), strict=True):
        torch.testing.assert_close(a, b)


def test_graphddpm_preset_and_config_round_trip():
    preset = GraphDDPMConfig(optimizer_lr=3e-4).get_optimizer_preset()
    assert isinstance(preset, FusedAdamWConfig) and preset.type == "adamw_fused" and preset.lr == 3e-4
    decoded = draccus.decode(OptimizerConfig, {"type": "adamw_fused", **draccus.encode(preset)})
    assert decoded == preset
