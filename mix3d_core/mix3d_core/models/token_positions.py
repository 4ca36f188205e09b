"""Where an image token sits: fixed 2D sin-cos codes of patch row / column, and the per-view
position code the policy adds to VGGT geometry tokens on their way into fusion.

Why the tiny policy needs it: its VGGT patchifies with a conv and adds no absolute position (only
RoPE inside attention), and the DiT's cross-attention is permutation-invariant over its context,
so without a code nothing tells the action expert where in which image a geometry token sits; an
object's location can then reach the expert only through what the token content happens to say.
The paper's VGGT-1B needs no such code: its DINOv2 patch embedding adds a learned absolute
position embedding to every patch before the aggregator, so its tokens already carry it (the full
preset therefore leaves `PolicyConfig.geo_position = "none"`). MLLM visual tokens carry position
too (Qwen3-VL's learned vision position grid and M-RoPE). The paper is silent on the form of the
code for a tiny VGGT: ours is the fixed 2D sin-cos of MAE / DiT for row and column plus a learned
view embedding (zero at init, so training starts from the plain code).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

POSITION_CODES = ("none", "sincos")


def sincos_1d(positions: Tensor, dim: int) -> Tensor:
    """positions [N] -> [N, dim] = [sin(p w_k), cos(p w_k)], w_k = 10000^(-k / (dim/2))."""
    if dim % 2:
        raise ValueError(f"sincos_1d needs an even dim, got {dim}")
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=positions.device) / half)
    angles = positions.float()[:, None] * freq  # [N, half]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)  # [N, dim]


def sincos_2d(rows: int, cols: int, dim: int, device=None) -> Tensor:
    """-> [rows*cols, dim] row-major; half the channels encode the row, half the column."""
    if dim % 4:
        raise ValueError(f"sincos_2d needs dim divisible by 4, got {dim}")
    r = sincos_1d(torch.arange(rows, device=device), dim // 2)  # [rows, dim/2]
    c = sincos_1d(torch.arange(cols, device=device), dim // 2)  # [cols, dim/2]
    er = r[:, None].expand(rows, cols, dim // 2)
    ec = c[None].expand(rows, cols, dim // 2)
    return torch.cat([er, ec], dim=-1).reshape(rows * cols, dim)  # [rows*cols, dim]


def patch_position_code(num_views: int, grid_h: int, grid_w: int, dim: int) -> Tensor:
    """A fixed code for V views of grid_h x grid_w patches, views flattened as the VGGT tokens are
    (`[V*h*w, dim]`): the 2D sin-cos of row and column, plus a fixed sin-cos of the view index
    (spaced by the grid's size, so views do not alias rows) on the same channels. Used where no
    parameter may be learned (probes); the policy learns its view embedding instead."""
    grid = sincos_2d(grid_h, grid_w, dim)  # [h*w, dim]
    view = sincos_1d(torch.arange(num_views) * (grid_h + grid_w), dim)  # [V, dim]
    return (grid[None] + view[:, None]).reshape(num_views * grid_h * grid_w, dim)  # [V*h*w, dim]


class GeoPositionCode(nn.Module):
    """geo [B, V*P, C] -> geo + sincos(row, col) + view_embed[v]; P = grid*grid patches per view."""

    def __init__(self, num_views: int, grid: int, dim: int) -> None:
        super().__init__()
        self.num_views, self.grid, self.dim = num_views, grid, dim
        # deterministic, so not stored in checkpoints (persistent=False): rebuilt from the config
        self.register_buffer("code", sincos_2d(grid, grid, dim).repeat(num_views, 1), persistent=False)  # [V*P, C]
        self.view_embed = nn.Parameter(torch.zeros(num_views, dim))  # [V, C]

    def forward(self, geo: Tensor) -> Tensor:
        n = self.code.shape[0]
        if geo.dim() != 3 or geo.shape[1] != n or geo.shape[2] != self.dim:
            raise ValueError(f"geometry tokens must be [B, {n}, {self.dim}] ({self.num_views} views of "
                             f"{self.grid}x{self.grid} patches), got {tuple(geo.shape)}")
        views = self.view_embed.repeat_interleave(self.grid * self.grid, dim=0)  # [V*P, C]
        return geo + (self.code + views).to(geo.dtype)  # [B, V*P, C]


__all__ = ["POSITION_CODES", "GeoPositionCode", "patch_position_code", "sincos_1d", "sincos_2d"]
