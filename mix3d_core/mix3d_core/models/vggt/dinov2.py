"""DINOv2 ViT with register tokens, the patch embedder of VGGT (`aggregator.patch_embed.*`).

Key names follow the official `vggt/layers/vision_transformer.py` (unchunked blocks):
`cls_token`, `pos_embed`, `register_tokens`, `mask_token`, `patch_embed.proj.*`, `blocks.N.*`,
`norm.*`. Only the forward VGGT uses is implemented: normalised patch tokens of one image batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.init import trunc_normal_

from .layers import Block, PatchEmbed


@dataclass(frozen=True)
class DinoVariant:
    embed_dim: int
    depth: int
    num_heads: int
    mlp_ratio: float = 4.0


# The `patch_embed` names VGGT's Aggregator accepts for a DINOv2 backbone.
DINOV2_VARIANTS: dict[str, DinoVariant] = {
    "dinov2_vits14_reg": DinoVariant(embed_dim=384, depth=12, num_heads=6),
    "dinov2_vitb14_reg": DinoVariant(embed_dim=768, depth=12, num_heads=12),
    "dinov2_vitl14_reg": DinoVariant(embed_dim=1024, depth=24, num_heads=16),
}


class DinoVisionTransformer(nn.Module):
    """ViT encoder producing `x_norm_patchtokens` [N, P, D] (and cls/register tokens)."""

    def __init__(
        self,
        img_size: int = 518,
        patch_size: int = 14,
        in_chans: int = 3,
        embed_dim: int = 1024,
        depth: int = 24,
        num_heads: int = 16,
        mlp_ratio: float = 4.0,
        num_register_tokens: int = 4,
        init_values: float | None = 1.0,
        interpolate_antialias: bool = True,
        interpolate_offset: float = 0.0,
    ) -> None:
        super().__init__()
        norm_layer = partial(nn.LayerNorm, eps=1e-6)
        self.embed_dim = embed_dim
        self.patch_size = patch_size
        self.num_register_tokens = num_register_tokens
        self.interpolate_antialias = interpolate_antialias
        self.interpolate_offset = interpolate_offset

        self.patch_embed = PatchEmbed(img_size=img_size, patch_size=patch_size, in_chans=in_chans, embed_dim=embed_dim)
        num_patches = self.patch_embed.num_patches
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, num_patches + 1, embed_dim))
        self.register_tokens = (
            nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim)) if num_register_tokens else None
        )
        self.blocks = nn.ModuleList(
            [
                Block(
                    dim=embed_dim,
                    num_heads=num_heads,
                    mlp_ratio=mlp_ratio,
                    init_values=init_values,
                    norm_layer=norm_layer,
                )
                for _ in range(depth)
            ]
        )
        self.norm = norm_layer(embed_dim)
        # Kept (frozen) because the official checkpoint stores it; VGGT never masks patches.
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim), requires_grad=False)
        self._init_weights()

    def _init_weights(self) -> None:
        trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def interpolate_pos_encoding(self, num_tokens: int, height: int, width: int) -> Tensor:
        """Resample the square learned patch position grid to (height/p, width/p): [1, 1+P, D]."""
        n_pos = self.pos_embed.shape[1] - 1
        gh, gw = height // self.patch_size, width // self.patch_size
        if num_tokens - 1 == n_pos and gh == gw:
            return self.pos_embed
        dtype = self.pos_embed.dtype
        pos = self.pos_embed.float()
        side = int(math.sqrt(n_pos))
        if side * side != n_pos:
            raise ValueError(f"DINOv2 pos_embed holds {n_pos} patch positions, not a square grid")
        grid = pos[:, 1:].reshape(1, side, side, -1).permute(0, 3, 1, 2)  # [1, D, side, side]
        if self.interpolate_offset:
            scale = ((gh + self.interpolate_offset) / side, (gw + self.interpolate_offset) / side)
            grid = F.interpolate(grid, scale_factor=scale, mode="bicubic", antialias=self.interpolate_antialias)
        else:
            grid = F.interpolate(grid, size=(gh, gw), mode="bicubic", antialias=self.interpolate_antialias)
        grid = grid.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)  # [1, P, D]
        return torch.cat((pos[:, :1], grid), dim=1).to(dtype)  # [1, 1+P, D]

    def forward_features(self, x: Tensor) -> dict[str, Tensor]:
        n, _, h, w = x.shape
        tokens = self.patch_embed(x)  # [N, P, D]
        tokens = torch.cat((self.cls_token.expand(n, -1, -1), tokens), dim=1)  # [N, 1+P, D]
        tokens = tokens + self.interpolate_pos_encoding(tokens.shape[1], h, w)
        if self.register_tokens is not None:
            # registers get no position embedding, and sit between cls and patches
            regs = self.register_tokens.expand(n, -1, -1)  # [N, R, D]
            tokens = torch.cat((tokens[:, :1], regs, tokens[:, 1:]), dim=1)  # [N, 1+R+P, D]
        for blk in self.blocks:
            tokens = blk(tokens)
        normed = self.norm(tokens)
        r = self.num_register_tokens
        return {
            "x_norm_clstoken": normed[:, 0],  # [N, D]
            "x_norm_regtokens": normed[:, 1 : r + 1],  # [N, R, D]
            "x_norm_patchtokens": normed[:, r + 1 :],  # [N, P, D]
            "x_prenorm": tokens,
        }

    def forward(self, x: Tensor) -> Tensor:
        """Normalised patch tokens [N, P, D] of images [N, 3, H, W] (already ImageNet-normalised)."""
        return self.forward_features(x)["x_norm_patchtokens"]


def build_dinov2(name: str, *, img_size: int, patch_size: int, num_register_tokens: int) -> DinoVisionTransformer:
    """The DINOv2 variant `name` as VGGT builds it (LayerScale init 1.0, antialiased resampling)."""
    if name not in DINOV2_VARIANTS:
        raise ValueError(f"unknown DINOv2 patch embed {name!r}; choose one of {sorted(DINOV2_VARIANTS)}")
    v = DINOV2_VARIANTS[name]
    return DinoVisionTransformer(
        img_size=img_size,
        patch_size=patch_size,
        embed_dim=v.embed_dim,
        depth=v.depth,
        num_heads=v.num_heads,
        mlp_ratio=v.mlp_ratio,
        num_register_tokens=num_register_tokens,
        init_values=1.0,
        interpolate_antialias=True,
        interpolate_offset=0.0,
    )
