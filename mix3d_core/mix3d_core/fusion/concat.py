"""`concat`: GateMixer-processed VGGT tokens appended to the MLLM hidden states (paper app. B (3)).

GateMixer: VGGT's 2C output is [frame-attention half ; global-attention half]. A learnable
per-channel gate, conditioned on both halves, blends them, and a projection maps the blend to the
MLLM width D:  g = sigmoid(W_mix [x_frame ; x_global]),  m = g * x_frame + (1 - g) * x_global,
F_geo = W_out LN(m).  Concat then gives H_cond = [H ; F_geo] (pi-style: the same F_geo appended
to every selected layer), leaving cross-modal interaction to the action expert.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from .base import Conditioning, FusionConfig, FusionScheme, extend_mask, mllm_layers, register_fusion


class GateMixer(nn.Module):
    """`[B, N, 2C]` VGGT tokens -> `[B, N, D]`."""

    def __init__(self, d_vggt: int, d_model: int) -> None:
        super().__init__()
        c = d_vggt // 2
        self.w_mix = nn.Linear(d_vggt, c)
        self.norm = nn.LayerNorm(c)
        self.w_out = nn.Linear(c, d_model)

    def forward(self, geo: Tensor) -> Tensor:
        frame, glob = geo.chunk(2, dim=-1)  # [B, N, C] each
        g = self.w_mix(geo).sigmoid()  # [B, N, C]
        return self.w_out(self.norm(g * frame + (1.0 - g) * glob))  # [B, N, D]


def append_tokens(layers: list[Tensor], mask: Tensor, extra: list[Tensor]) -> Conditioning:
    """H_cond^(i) = [H^(i) ; extra^(i)] with the mask extended over the appended tokens."""
    tokens = [torch.cat([h, e.to(h.dtype)], dim=1) for h, e in zip(layers, extra)]  # [B, L + N, D]
    masks = [extend_mask(mask, e.shape[1]) for e in extra]  # [B, L + N]
    return Conditioning(tokens, masks)


@register_fusion("concat")
class ConcatFusion(FusionScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.mixer = GateMixer(cfg.d_vggt, cfg.d_model)

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        layers, mask = mllm_layers(out, self.cfg.num_layers)
        f_geo = self.mixer(self.require_geo(geo))  # [B, N, D]
        return append_tokens(layers, mask, [f_geo] * len(layers))
