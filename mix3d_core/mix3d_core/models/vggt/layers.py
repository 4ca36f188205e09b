"""Transformer building blocks of VGGT: patch embedding, 2D RoPE, attention, MLP, LayerScale, Block.

Module and parameter names follow the official facebookresearch/vggt `vggt/layers/*` so that the
official checkpoint loads with `strict=True` (e.g. `attn.qkv`, `attn.q_norm`, `ls1.gamma`,
`mlp.fc1`, `patch_embed.proj`).
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class LayerScale(nn.Module):
    """Per-channel learnable residual scale (CaiT); parameter name `gamma` as in DINOv2/VGGT."""

    def __init__(self, dim: int, init_values: float = 1e-5) -> None:
        super().__init__()
        self.init_values = float(init_values)
        self.gamma = nn.Parameter(torch.full((dim,), self.init_values))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    """fc1 -> act -> drop -> fc2 -> drop."""

    def __init__(
        self,
        in_features: int,
        hidden_features: int | None = None,
        out_features: int | None = None,
        act_layer: Callable[[], nn.Module] = nn.GELU,
        drop: float = 0.0,
        bias: bool = True,
    ) -> None:
        super().__init__()
        out_features = out_features or in_features
        hidden_features = hidden_features or in_features
        self.fc1 = nn.Linear(in_features, hidden_features, bias=bias)
        self.act = act_layer()
        self.fc2 = nn.Linear(hidden_features, out_features, bias=bias)
        self.drop = nn.Dropout(drop)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class PatchEmbed(nn.Module):
    """Non-overlapping conv patchify: [N, C_in, H, W] -> [N, (H/p)*(W/p), D]."""

    def __init__(self, img_size: int = 518, patch_size: int = 14, in_chans: int = 3, embed_dim: int = 1024) -> None:
        super().__init__()
        self.img_size = img_size
        self.patch_size = patch_size
        self.num_patches = (img_size // patch_size) ** 2
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        _, _, h, w = x.shape
        p = self.patch_size
        if h % p or w % p:
            raise ValueError(f"PatchEmbed: image size {h}x{w} is not a multiple of patch_size {p}")
        x = self.proj(x)  # [N, D, H/p, W/p]
        return x.flatten(2).transpose(1, 2)  # [N, P, D]


def patch_positions(batch: int, grid_h: int, grid_w: int, device: torch.device | str) -> Tensor:
    """Integer (y, x) grid coordinates of the patches, row-major: [batch, grid_h*grid_w, 2]."""
    ys = torch.arange(grid_h, device=device)
    xs = torch.arange(grid_w, device=device)
    pos = torch.cartesian_prod(ys, xs)  # [P, 2]
    return pos.view(1, grid_h * grid_w, 2).expand(batch, -1, -1).clone()  # [B, P, 2]


class RotaryPositionEmbedding2D(nn.Module):
    """2D rotary embedding: the first half of the head dim rotates with y, the second with x.

    Within each half, channel i and i + d/2 form a rotation pair with angle pos * base^(-2i/d), the
    rotate-half convention of the official VGGT RoPE (so pretrained weights see the same geometry).
    """

    def __init__(self, frequency: float = 100.0, scaling_factor: float = 1.0) -> None:
        super().__init__()
        self.base_frequency = float(frequency)
        self.scaling_factor = float(scaling_factor)
        self._cache: dict[tuple, tuple[Tensor, Tensor]] = {}

    def _cos_sin(self, dim: int, length: int, device: torch.device, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        key = (dim, length, device, dtype)
        if key not in self._cache:
            exponents = torch.arange(0, dim, 2, device=device).float() / dim
            inv_freq = 1.0 / (self.base_frequency**exponents)  # [dim/2]
            angles = torch.outer(torch.arange(length, device=device, dtype=inv_freq.dtype), inv_freq)  # [L, dim/2]
            angles = torch.cat((angles, angles), dim=-1)  # [L, dim]
            self._cache[key] = (angles.cos().to(dtype), angles.sin().to(dtype))
        return self._cache[key]

    @staticmethod
    def _rotate_half(x: Tensor) -> Tensor:
        x1, x2 = x.chunk(2, dim=-1)
        return torch.cat((-x2, x1), dim=-1)

    def _rope_1d(self, x: Tensor, pos: Tensor, cos_t: Tensor, sin_t: Tensor) -> Tensor:
        cos = F.embedding(pos, cos_t)[:, None]  # [B, 1, N, d]
        sin = F.embedding(pos, sin_t)[:, None]  # [B, 1, N, d]
        return x * cos + self._rotate_half(x) * sin

    def forward(self, tokens: Tensor, positions: Tensor) -> Tensor:
        """tokens [B, heads, N, D] (D divisible by 4), positions [B, N, 2] integer (y, x)."""
        if tokens.shape[-1] % 4:
            raise ValueError(f"2D RoPE needs a head dim divisible by 4, got {tokens.shape[-1]}")
        if positions.ndim != 3 or positions.shape[-1] != 2:
            raise ValueError(f"RoPE positions must be [B, N, 2], got {tuple(positions.shape)}")
        half = tokens.shape[-1] // 2
        length = int(positions.max()) + 1
        cos_t, sin_t = self._cos_sin(half, length, tokens.device, tokens.dtype)
        ty, tx = tokens.chunk(2, dim=-1)
        ty = self._rope_1d(ty, positions[..., 0].long(), cos_t, sin_t)
        tx = self._rope_1d(tx, positions[..., 1].long(), cos_t, sin_t)
        return torch.cat((ty, tx), dim=-1)


class Attention(nn.Module):
    """Multi-head self-attention with optional per-head QK LayerNorm and 2D RoPE (fused SDPA)."""

    def __init__(
        self,
        dim: int,
        num_heads: int = 8,
        qkv_bias: bool = True,
        proj_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        norm_layer: Callable[[int], nn.Module] = nn.LayerNorm,
        qk_norm: bool = False,
        rope: RotaryPositionEmbedding2D | None = None,
    ) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"Attention: dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.q_norm = norm_layer(self.head_dim) if qk_norm else nn.Identity()
        self.k_norm = norm_layer(self.head_dim) if qk_norm else nn.Identity()
        self.attn_drop = attn_drop
        self.proj = nn.Linear(dim, dim, bias=proj_bias)
        self.proj_drop = nn.Dropout(proj_drop)
        self.rope = rope

    def forward(self, x: Tensor, pos: Tensor | None = None) -> Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)  # [3, B, h, N, d]
        q, k, v = qkv.unbind(0)  # each [B, h, N, d]
        q, k = self.q_norm(q), self.k_norm(k)
        if self.rope is not None:
            if pos is None:
                raise ValueError("Attention with RoPE needs token positions `pos`")
            q, k = self.rope(q, pos), self.rope(k, pos)
        x = F.scaled_dot_product_attention(q, k, v, dropout_p=self.attn_drop if self.training else 0.0)  # [B, h, N, d]
        x = x.transpose(1, 2).reshape(b, n, c)  # [B, N, C]
        return self.proj_drop(self.proj(x))


class Block(nn.Module):
    """Pre-norm transformer block: x + ls1(attn(norm1 x)), then x + ls2(mlp(norm2 x))."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        proj_bias: bool = True,
        ffn_bias: bool = True,
        drop: float = 0.0,
        attn_drop: float = 0.0,
        init_values: float | None = None,
        act_layer: Callable[[], nn.Module] = nn.GELU,
        norm_layer: Callable[[int], nn.Module] = nn.LayerNorm,
        qk_norm: bool = False,
        rope: RotaryPositionEmbedding2D | None = None,
    ) -> None:
        super().__init__()
        self.norm1 = norm_layer(dim)
        self.attn = Attention(
            dim,
            num_heads=num_heads,
            qkv_bias=qkv_bias,
            proj_bias=proj_bias,
            attn_drop=attn_drop,
            proj_drop=drop,
            qk_norm=qk_norm,
            rope=rope,
        )
        # No LayerScale when init_values is falsy, as in DINOv2 (then no `ls*.gamma` keys exist).
        self.ls1 = LayerScale(dim, init_values) if init_values else nn.Identity()
        self.norm2 = norm_layer(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), act_layer=act_layer, drop=drop, bias=ffn_bias)
        self.ls2 = LayerScale(dim, init_values) if init_values else nn.Identity()

    def forward(self, x: Tensor, pos: Tensor | None = None) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), pos=pos))
        return x + self.ls2(self.mlp(self.norm2(x)))
