"""Geometry features for fusion: last aggregator layer, patch tokens only, views concatenated."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .aggregator import Aggregator
from .vggt import VGGT


def _aggregator_of(model: VGGT | Aggregator) -> Aggregator:
    if isinstance(model, VGGT):
        return model.aggregator
    if isinstance(model, Aggregator):
        return model
    raise TypeError(f"geometry_features needs a VGGT or an Aggregator, got {type(model).__name__}")


def geometry_features(model: VGGT | Aggregator, images: Tensor, *, requires_grad: bool = False) -> Tensor:
    """images [B, V, 3, H, W] in [0, 1] -> F_vggt [B, V*P, 2C].

    Camera and register tokens are skipped; view v's P patch tokens occupy rows v*P .. (v+1)*P-1
    in row-major patch order. Runs without autograd unless `requires_grad` (VGGT is frozen in mix3d).
    """
    agg = _aggregator_of(model)
    with torch.set_grad_enabled(requires_grad and torch.is_grad_enabled()):
        (last,), start = agg(images, layers=[-1])  # [B, V, 1+R+P, 2C]
    patches = last[:, :, start:]  # [B, V, P, 2C]
    b, v, p, c = patches.shape
    return patches.reshape(b, v * p, c)  # [B, V*P, 2C]


class GeometryEncoder(nn.Module):
    """A frozen aggregator as a callable `geo(images) -> [B, V*P, 2C]` (always in eval mode)."""

    def __init__(self, model: VGGT | Aggregator) -> None:
        super().__init__()
        self.aggregator = _aggregator_of(model)
        self.aggregator.requires_grad_(False)
        self.aggregator.eval()

    def train(self, mode: bool = True) -> "GeometryEncoder":
        # Frozen: a policy's .train() must not switch dropout / checkpointing on here.
        return super().train(False)

    @property
    def out_dim(self) -> int:
        return self.aggregator.out_dim

    def num_tokens(self, height: int, width: int, views: int = 1) -> int:
        p = self.aggregator.patch_size
        return views * (height // p) * (width // p)

    def forward(self, images: Tensor) -> Tensor:
        return geometry_features(self.aggregator, images)
