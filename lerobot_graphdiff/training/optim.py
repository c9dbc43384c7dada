"""Optimizer configs registered with LeRobot's ``OptimizerConfig`` choice registry."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from lerobot.optim.optimizers import AdamWConfig, OptimizerConfig, OptimizerParams


@OptimizerConfig.register_subclass("adamw_fused")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    """LeRobot's ``adamw`` with PyTorch's fused kernel: the same update rule and fields, one kernel for all
    parameters. GraphDDPM on CPU (1.2 M parameters in ~110 tensors): 1.3 ms per step instead of 7.1 ms with the
    per-tensor loop PyTorch uses for CPU tensors (measured on 2 cores; ~6 % of a Lift training step)."""

    def build(self, params: OptimizerParams) -> torch.optim.Optimizer:
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        return torch.optim.AdamW(params, fused=True, **kwargs)
