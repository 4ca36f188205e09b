"""`early`: VGGT tokens join the MLLM input sequence (paper app. B (2)):

    X_fused = [X_input ; W_proj F_VGGT]          [B, L + N, D]

An input hook of the MLLM appends the projected tokens right after each sample's last real
token (the prompt is right-padded), as real tokens with text-like M-RoPE positions continuing
the prompt's (`mix3d_core.models.mllm.insert_tokens` keeps mask, visual mask and positions
consistent). The whole decoder then mixes them with the prompt by self-attention; the
conditioning is the MLLM output over the fused sequence (the geometry positions included).
"""
from __future__ import annotations

from torch import nn

from ._mllm_hooks import MLLMHookScheme
from .base import FusionConfig, register_fusion


@register_fusion("early")
class EarlyFusion(MLLMHookScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)

    def _register(self, mllm):
        return [mllm.register_input_hook(self._inject)]

    def _inject(self, inp):
        from mix3d_core.models.mllm import insert_tokens

        geo = self.require_geo(self._geo)
        tokens = self.w_proj(geo.to(self.w_proj.weight.dtype))  # [B, N, D]
        new, _ = insert_tokens(inp, tokens.to(inp.embeds.dtype), "end")
        return new
