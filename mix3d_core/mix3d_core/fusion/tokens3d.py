"""`tokens3d`: a learnable <|vggt|> token carries geometry, learnt by alignment (app. B (6)):

    L_align = 1 - cos(W_align h_vggt, W_proj f_VGGT)          L = L_action + lambda L_align

The token is a learnable embedding `[D]` appended by an MLLM input hook after each sample's last
real token; it is equivalent to a new vocabulary entry <|vggt|> but leaves the MLLM's embedding
matrix (and tokenizer) untouched, so detach() restores the MLLM exactly. h_vggt is its last-layer
hidden state; f_VGGT is the VGGT patch tokens mean-pooled over all views and patches
`[B, 2C]`. lambda = FusionConfig.align_weight. VGGT is not needed at inference: with geo None
the token is still appended and no loss is computed. The conditioning is the MLLM output with
the token included.
"""
from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._mllm_hooks import MLLMHookScheme
from .base import Conditioning, FusionConfig, register_fusion


@register_fusion("tokens3d")
class Tokens3DFusion(MLLMHookScheme):
    needs_vggt_at_inference = False

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        # initialised like a transformer embedding row (std 0.02)
        self.vggt_token = nn.Parameter(torch.randn(cfg.d_model) * 0.02)  # [D]
        self.w_align = nn.Linear(cfg.d_model, cfg.d_model)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)
        self._index: Tensor | None = None

    def _register(self, mllm):
        return [mllm.register_input_hook(self._inject)]

    def _inject(self, inp):
        from mix3d_core.models.mllm import insert_tokens

        b = inp.embeds.shape[0]
        tok = self.vggt_token.to(inp.embeds.dtype).expand(b, 1, -1)  # [B, 1, D]
        new, self._index = insert_tokens(inp, tok, "end")  # index [B, 1]
        return new

    def vggt_hidden(self, out: Any) -> Tensor:
        """Last-layer hidden state of the <|vggt|> token of the last forward -> [B, D]."""
        if self._index is None:
            raise RuntimeError("tokens3d: no MLLM forward ran since attach()")
        idx = self._index.to(out.hidden.device)  # [B, 1]
        return out.hidden.gather(1, idx.unsqueeze(-1).expand(-1, 1, out.hidden.shape[-1]))[:, 0]

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        if geo is not None:
            geo = self.require_geo(geo)
            h = self.vggt_hidden(out).to(self.w_align.weight.dtype)  # [B, D]
            f = geo.to(self.w_proj.weight.dtype).mean(dim=1)  # [B, 2C]
            cos = F.cosine_similarity(self.w_align(h), self.w_proj(f), dim=-1)  # [B]
            self._aux["align"] = (1.0 - cos).mean()
        return super().fuse(out, geo)
