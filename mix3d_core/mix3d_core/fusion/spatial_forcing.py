"""`spatial_forcing`: align layer-k visual tokens to VGGT features in training only (app. B (8)):

    L_align = 1 - mean_j cos(BN-MLP(H^(k)_vis,j), F_VGGT,j + E_pos,j)     L = L_action + a L_align

(the paper writes -1/N sum cos; the constant 1 keeps the loss >= 0 and changes no gradient).
- H^(k)_vis: the visual tokens of the output of decoder layer k (FusionConfig.layer_index,
  default the middle layer), read by a forward hook that leaves the output unchanged.
- BN-MLP: Linear(D, D) -> BatchNorm1d -> GELU -> Linear(D, 2C), applied per visual token.
- F_VGGT: each view's P patch tokens as their (hp, wp) grid, resampled (bilinear, antialiased)
  to that view's visual-token grid (rows, cols) so target j sits on the same image region as
  visual token j; the VGGT grid is taken to have the image's aspect ratio (hp * wp = P).
  The target is layer-normalised per token (no affine) so its scale is comparable to E_pos.
- E_pos: fixed 2D sine-cosine embedding of the (row, col) of each visual token, width 2C.
  Fixed rather than learnt: a learnt target could drift to make the loss trivial.
- a = FusionConfig.align_weight. With geo None (inference) nothing is captured or computed:
  VGGT and the projector are unused, zero overhead. The conditioning is the MLLM output.
"""
from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mix3d_core.models.token_positions import sincos_2d

from ._mllm_hooks import MLLMHookScheme, output_hidden
from .base import Conditioning, FusionConfig, register_fusion


def geo_on_visual_grid(geo: Tensor, num_views: int, grid: tuple[int, int]) -> Tensor:
    """geo [B, V*P, C2] -> [B, V*rows*cols, C2], each view resampled to the visual-token grid."""
    b, vp, c2 = geo.shape
    if vp % num_views:
        raise ValueError(f"spatial_forcing: {vp} VGGT tokens do not split over {num_views} views")
    p = vp // num_views
    rows, cols = grid
    hp = max(1, round(math.sqrt(p * rows / cols)))
    wp = p // hp
    if hp * wp != p:
        raise ValueError(
            f"spatial_forcing: {p} VGGT patches per view do not form a grid with the visual "
            f"tokens' aspect ratio {rows}x{cols}")
    x = geo.reshape(b * num_views, hp, wp, c2).permute(0, 3, 1, 2)  # [B*V, C2, hp, wp]
    if (hp, wp) != (rows, cols):
        x = F.interpolate(x, size=(rows, cols), mode="bilinear", align_corners=False, antialias=True)
    return x.permute(0, 2, 3, 1).reshape(b, num_views * rows * cols, c2)  # [B, V*rows*cols, C2]


@register_fusion("spatial_forcing")
class SpatialForcing(MLLMHookScheme):
    needs_vggt_at_inference = False

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        d = cfg.d_model
        self.projector = nn.Sequential(
            nn.Linear(d, d), nn.BatchNorm1d(d), nn.GELU(), nn.Linear(d, cfg.d_vggt))
        self._captured: Tensor | None = None
        self.hooked_layer: int | None = None

    def _register(self, mllm):
        self.hooked_layer = self.layer_index(mllm)
        return [mllm.decoder_layers[self.hooked_layer].register_forward_hook(self._capture)]

    def _capture(self, module, args, output) -> None:
        self._captured = output_hidden(output) if self._geo is not None else None

    def begin(self, geo: Tensor | None) -> None:
        super().begin(geo)
        self._captured = None

    def alignment_loss(self, h: Tensor, visual_mask: Tensor, geo: Tensor, num_views: int,
                       grid: tuple[int, int]) -> Tensor:
        dtype = self.projector[0].weight.dtype
        vis = h[visual_mask].to(dtype)  # [B*V*n, D], per sample: views in order, row-major
        target = geo_on_visual_grid(geo.to(dtype), num_views, grid)  # [B, V*n, 2C]
        target = F.layer_norm(target, target.shape[-1:])
        pos = sincos_2d(*grid, self.cfg.d_vggt, device=geo.device).repeat(num_views, 1)  # [V*n, 2C]
        target = (target + pos.to(dtype)).reshape(-1, self.cfg.d_vggt)  # [B*V*n, 2C]
        if vis.shape[0] != target.shape[0]:
            raise ValueError(f"spatial_forcing: {vis.shape[0]} visual tokens vs {target.shape[0]} targets")
        cos = F.cosine_similarity(self.projector(vis), target.detach(), dim=-1)  # [B*V*n]
        return 1.0 - cos.mean()

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        if geo is not None:
            if self._captured is None:
                raise RuntimeError("spatial_forcing: begin(geo) was not called before the MLLM forward")
            geo = self.require_geo(geo)
            self._aux["align"] = self.alignment_loss(
                self._captured, out.visual_mask, geo, out.num_views, out.visual_grid)
            self._captured = None
        return super().fuse(out, geo)
