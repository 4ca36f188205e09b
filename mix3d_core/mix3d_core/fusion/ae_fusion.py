"""`ae_fusion`: late fusion inside the action expert (paper app. B (1)).

The MLLM conditioning is left unchanged; the projected VGGT tokens F'_VGGT = W_proj F_VGGT go to
`Conditioning.extra`, which the expert attends with a second cross-attention in parallel with the
MLLM cross-attention (the two outputs are summed; ActionExpertConfig.extra_cross_attn must be on,
the policy sets it for this scheme).
"""
from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from .base import Conditioning, FusionConfig, FusionScheme, mllm_layers, register_fusion


@register_fusion("ae_fusion")
class AEFusion(FusionScheme):
    uses_extra_context = True

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        layers, mask = mllm_layers(out, self.cfg.num_layers)
        extra = self.w_proj(self.require_geo(geo)).to(layers[0].dtype)  # [B, N, D]
        return Conditioning(layers, [mask] * len(layers), extra=extra, extra_mask=None)
