"""`cross_attn`: GateMixer VGGT tokens refined by a residual cross-attention to the MLLM hidden
states, then appended (paper app. B (4)):

    F_geo' = CrossAttn(q=F_geo, k=H, v=H) + F_geo,    H_cond = [H ; F_geo']

Padding tokens of H are masked out of the attention. pi-style: one cross-attention per selected
layer (each refines the shared F_geo against its own H^(i)).
"""
from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from .base import Conditioning, FusionConfig, FusionScheme, mllm_layers, register_fusion
from .concat import GateMixer, append_tokens


@register_fusion("cross_attn")
class CrossAttnFusion(FusionScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.mixer = GateMixer(cfg.d_vggt, cfg.d_model)
        self.attn = nn.ModuleList(
            nn.MultiheadAttention(cfg.d_model, cfg.num_heads, batch_first=True)
            for _ in range(cfg.num_layers)
        )

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        layers, mask = mllm_layers(out, self.cfg.num_layers)
        f_geo = self.mixer(self.require_geo(geo))  # [B, N, D]
        refined = []
        for attn, h in zip(self.attn, layers):
            q = f_geo.to(h.dtype)
            a, _ = attn(q, h, h, key_padding_mask=~mask, need_weights=False)  # [B, N, D]
            refined.append(a + q)  # [B, N, D]
        return append_tokens(layers, mask, refined)
