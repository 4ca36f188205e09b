"""Inference-time corruption of VGGT features (paper section 5.3 (b), 3D information sensitivity).

`zero`:    every geometry token becomes the zero vector.
`noise`:   Gaussian noise with the same mean and std as the features it replaces (per sample and
           channel, over the V*P tokens), so a scheme sees inputs of the right scale but without
           geometric content; a gain that survives this would come from extra width, not 3D.
`shuffle`: the tokens of each sample permuted across positions (views and patches): the same
           values, so the same statistics, but no longer where they were seen. Only a consumer
           that knows a token's position can tell (a position code added after the corruption,
           or an object head reading per-patch maps); to a set-attention over unplaced tokens
           the shuffle is invisible.

`CorruptedInput` corrupts the input of one module and leaves the tensor its caller holds as it
was: wrapped around the policy's position code (`VLAPolicy.geo_position`, which only the fusion
path's tokens pass through), it corrupts what the fusion scheme reads while the object tokens
still see the clean VGGT tokens.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

CORRUPTIONS = ("none", "zero", "noise", "shuffle")


def corrupt_geometry(geo: Tensor, mode: str, generator: torch.Generator | None = None) -> Tensor:
    """`geo [B, N, 2C]` -> the same shape, corrupted per `mode` (one of CORRUPTIONS)."""
    if mode not in CORRUPTIONS:
        raise ValueError(f"unknown geometry corruption '{mode}'; choose from {CORRUPTIONS}")
    if mode == "none":
        return geo
    if mode == "zero":
        return torch.zeros_like(geo)
    if mode == "shuffle":
        b, n = geo.shape[:2]
        perm = torch.rand(b, n, generator=generator, device=geo.device).argsort(dim=1)  # [B, N]
        return torch.gather(geo, 1, perm.unsqueeze(-1).expand_as(geo))  # [B, N, 2C]
    mean = geo.mean(dim=1, keepdim=True)  # [B, 1, 2C]
    std = geo.std(dim=1, keepdim=True, unbiased=False)  # [B, 1, 2C]
    eps = torch.randn(geo.shape, generator=generator, device=geo.device, dtype=geo.dtype)
    return mean + std * eps  # [B, N, 2C]


class CorruptedInput(nn.Module):
    """`then(corrupt_geometry(x, mode))`; `then=None` is the identity (a policy without a
    position code). A test-time wrapper: it holds no parameters of its own."""

    def __init__(self, mode: str, then: nn.Module | None = None,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if mode not in CORRUPTIONS:
            raise ValueError(f"unknown geometry corruption '{mode}'; choose from {CORRUPTIONS}")
        self.mode, self.then, self.generator = mode, then, generator

    def forward(self, x: Tensor) -> Tensor:
        x = corrupt_geometry(x, self.mode, self.generator)
        return x if self.then is None else self.then(x)
