"""`visual`: MLLM 2D visual tokens query VGGT 3D tokens before the LLM (paper app. B (9)):

    T'_2D = LN(T_2D + CrossAttn(T_2D, T_3D, T_3D)),    T_3D = W_proj F_VGGT

A forward hook on the MLLM's vision encoder rewrites its merged visual tokens (`pooler_output`,
`[B*V*n, D]`, the views of one sample consecutive) before they are scattered into the prompt:
each sample's V*n tokens attend to that sample's V*P VGGT tokens. The LayerNorm is the paper's;
note it re-normalises the visual tokens, so unlike the adapter schemes this one changes the
MLLM's input statistics from the first step. The conditioning is the MLLM output as usual.
"""
from __future__ import annotations

from torch import nn

from ._mllm_hooks import MLLMHookScheme
from .base import FusionConfig, register_fusion


@register_fusion("visual")
class VisualFusion(MLLMHookScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)
        self.attn = nn.MultiheadAttention(cfg.d_model, cfg.num_heads, batch_first=True)
        self.norm = nn.LayerNorm(cfg.d_model)

    def _register(self, mllm):
        return [mllm.vision_encoder.register_forward_hook(self._inject)]

    def _inject(self, module, args, output):
        geo = self.require_geo(self._geo)
        t2d = output.pooler_output  # [B*V*n, D]
        b = geo.shape[0]
        if t2d.shape[0] % b:
            raise ValueError(f"visual fusion: {t2d.shape[0]} visual tokens do not split over batch {b}")
        dtype = self.w_proj.weight.dtype
        q = t2d.reshape(b, t2d.shape[0] // b, t2d.shape[-1]).to(dtype)  # [B, V*n, D]
        t3d = self.w_proj(geo.to(dtype))  # [B, V*P, D]
        a, _ = self.attn(q, t3d, t3d, need_weights=False)  # [B, V*n, D]
        output.pooler_output = self.norm(q + a).reshape_as(t2d).to(t2d.dtype)  # [B*V*n, D]
        return output
