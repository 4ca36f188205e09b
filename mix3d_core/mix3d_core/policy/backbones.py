"""The policy's two pretrained backbones, built from a PolicyConfig.

- `GeometryEncoder`: the VGGT aggregator only (the camera / depth / point heads are not used for
  conditioning, so they are not kept in the policy). `forward(images [B, V, 3, H, W] in [0, 1])`
  -> last aggregator layer, patch tokens only, views flattened: `[B, V*P, 2C]`.
- `build_mllm`: the `MLLMEncoder` described by `PolicyConfig.mllm` (tiny: built in code; full:
  loaded from `model_dir`).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import torch.nn.functional as F
from torch import Tensor, nn

from mix3d_core.models.mllm import MLLMEncoder
from mix3d_core.models.vggt.aggregator import Aggregator
from mix3d_core.models.vggt.vggt import VGGTConfig

if TYPE_CHECKING:
    from .config import PolicyConfig

logger = logging.getLogger(__name__)


class GeometryEncoder(nn.Module):
    def __init__(self, config: VGGTConfig, aggregator: Aggregator | None = None) -> None:
        super().__init__()
        self.config = config
        self.aggregator = aggregator if aggregator is not None else Aggregator(**config.aggregator_kwargs())

    @property
    def out_dim(self) -> int:
        return self.config.feature_dim

    def grid_side(self, image_size: int) -> int:
        return grid_side(self.config, image_size)

    def tokens_per_view(self, image_size: int) -> int:
        return grid_side(self.config, image_size) ** 2

    def _side(self, n: int) -> int:
        return _resized_side(self.config, n)

    def forward(self, images: Tensor) -> Tensor:
        b, v, _, h, w = images.shape
        hh, ww = self._side(h), self._side(w)
        if (hh, ww) != (h, w):
            # VGGT patchifies at patch_size: resize to the nearest multiple (as VGGT's own
            # preprocessing does) instead of cropping away image content
            flat = F.interpolate(images.reshape(b * v, 3, h, w), size=(hh, ww), mode="bilinear",
                                 align_corners=False, antialias=True)
            images = flat.reshape(b, v, 3, hh, ww)
        layers, start = self.aggregator(images, layers=[-1])
        patches = layers[0][:, :, start:]  # [B, V, P, 2C]
        return patches.reshape(b, -1, patches.shape[-1])  # [B, V*P, 2C]

    @classmethod
    def from_config(cls, cfg: "PolicyConfig", load_weights: bool = True) -> "GeometryEncoder":
        vcfg = cfg.vggt
        if not load_weights:
            return cls(vcfg)
        if cfg.vggt_path is None:
            if cfg.preset == "full":
                raise FileNotFoundError(
                    "PolicyConfig.vggt_path is None: the full preset needs VGGT-1B weights "
                    "(a local model.safetensors / .pt of facebook/VGGT-1B)"
                )
            logger.warning(
                "PolicyConfig.vggt_path is None: VGGT is randomly initialised (no geometry "
                "pretraining); pass a geometry-pretrained VGGT checkpoint for meaningful features"
            )
            return cls(vcfg)
        return cls(vcfg, load_aggregator(cfg.vggt_path, vcfg))


def _resized_side(vcfg: VGGTConfig, n: int) -> int:
    p = vcfg.patch_size
    return max(p, int(round(n / p)) * p)


def grid_side(vcfg: VGGTConfig, image_size: int) -> int:
    """Patches per side of a square view of `image_size` px (after the resize in forward). From
    the config alone: the stages that do not run VGGT size their fusion with it."""
    return _resized_side(vcfg, image_size) // vcfg.patch_size


def load_aggregator(path: str, vcfg: VGGTConfig) -> Aggregator:
    """The aggregator of the VGGT checkpoint at `path` (via `load_vggt`), or of the policy
    checkpoint at `path` (`frozen_source`)."""
    from mix3d_core.models.vggt import load_vggt

    from mix3d_core.policy.frozen_source import aggregator_from_policy, is_policy_checkpoint

    if not Path(path).exists():
        raise FileNotFoundError(f"VGGT checkpoint '{path}' does not exist")
    if is_policy_checkpoint(path):
        return aggregator_from_policy(path, vcfg)
    model = load_vggt(path, config=vcfg)
    return model.aggregator


def build_mllm(cfg: "PolicyConfig") -> MLLMEncoder:
    return MLLMEncoder.from_config(cfg.mllm)


__all__ = ["GeometryEncoder", "build_mllm", "grid_side", "load_aggregator"]
