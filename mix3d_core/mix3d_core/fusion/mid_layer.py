"""`mid_layer`: adapter cross-attention injected at MLLM decoder layer k (paper app. B (7)):

    H_out^(k) = H^(k) + alpha * CrossAttn(LN(H^(k)), F_geo, F_geo),    F_geo = W_proj F_VGGT

A forward hook on decoder layer k (FusionConfig.layer_index, default the middle layer
(n_layers - 1) // 2) replaces its output; every later layer sees the geometry-aware states.
alpha is a learnable scalar initialised to 1e-2: small enough that the pretrained MLLM starts
almost unchanged, non-zero so the attention weights get gradients from the first step (with
alpha = 0 only alpha itself would). The adapter computes in its own dtype (float32) and casts
back to the MLLM's. The conditioning is the MLLM output as usual.
"""
from __future__ import annotations

import torch
from torch import nn

from ._mllm_hooks import MLLMHookScheme, output_hidden, replace_output
from .base import FusionConfig, register_fusion

ALPHA_INIT = 1e-2


@register_fusion("mid_layer")
class MidLayerInjection(MLLMHookScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)
        self.norm = nn.LayerNorm(cfg.d_model)
        self.attn = nn.MultiheadAttention(cfg.d_model, cfg.num_heads, batch_first=True)
        self.alpha = nn.Parameter(torch.tensor(ALPHA_INIT))
        self.hooked_layer: int | None = None

    def _register(self, mllm):
        self.hooked_layer = self.layer_index(mllm)
        return [mllm.decoder_layers[self.hooked_layer].register_forward_hook(self._inject)]

    def _inject(self, module, args, output):
        h = output_hidden(output)  # [B, L, D]
        geo = self.require_geo(self._geo)
        dtype = self.w_proj.weight.dtype
        f_geo = self.w_proj(geo.to(dtype))  # [B, N, D]
        a, _ = self.attn(self.norm(h.to(dtype)), f_geo, f_geo, need_weights=False)  # [B, L, D]
        return replace_output(output, h + (self.alpha * a).to(h.dtype))
