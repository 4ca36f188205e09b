"""Inference-time corruption of VGGT features (paper section 5.3 (b), 3D information sensitivity).

`zero`:  every geometry token becomes the zero vector.
`noise`: Gaussian noise with the same mean and std as the features it replaces (per sample and
         channel, over the V*P tokens), so a scheme sees inputs of the right scale but without
         geometric content; a gain that survives this would come from extra width, not 3D.
"""
from __future__ import annotations

import torch
from torch import Tensor

CORRUPTIONS = ("none", "zero", "noise")


def corrupt_geometry(geo: Tensor, mode: str, generator: torch.Generator | None = None) -> Tensor:
    """`geo [B, N, 2C]` -> the same shape, corrupted per `mode` (one of CORRUPTIONS)."""
    if mode not in CORRUPTIONS:
        raise ValueError(f"unknown geometry corruption '{mode}'; choose from {CORRUPTIONS}")
    if mode == "none":
        return geo
    if mode == "zero":
        return torch.zeros_like(geo)
    mean = geo.mean(dim=1, keepdim=True)  # [B, 1, 2C]
    std = geo.std(dim=1, keepdim=True, unbiased=False)  # [B, 1, 2C]
    eps = torch.randn(geo.shape, generator=generator, device=geo.device, dtype=geo.dtype)
    return mean + std * eps  # [B, N, 2C]
