"""Small model helpers shared by every mix3d model part (benchmarks and reports use them)."""
from __future__ import annotations

from torch import nn


def count_parameters(module: nn.Module, *, trainable_only: bool = False) -> int:
    """Number of scalar parameters of `module` (works on meta-device modules too).

    Shared parameters are counted once, as `nn.Module.parameters()` yields them once.
    """
    if not isinstance(module, nn.Module):
        raise TypeError(f"count_parameters expects an nn.Module, got {type(module).__name__}")
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def count_tensors(module: nn.Module) -> int:
    """Number of tensors in `module.state_dict()` (parameters and persistent buffers)."""
    if not isinstance(module, nn.Module):
        raise TypeError(f"count_tensors expects an nn.Module, got {type(module).__name__}")
    return len(module.state_dict())
