"""`gated`: 3D-Mix semantic-conditioned gated fusion (paper section 4.1, equations 1-5).

    F_geo   = W_proj F_VGGT                                  [B, N, D]
    s       = mean_L H                                       [B, 1, D]
    g_j     = sigmoid(W_gate [s ; F_geo_j])                  [B, N, D]
    f_j     = g_j * W_s s + (1 - g_j) * W_g F_geo_j          [B, N, D]
    H_cond  = [H ; F_fused]                                  [B, L + N, D]

The mean over L is taken over real tokens only (the attention mask): the paper writes 1/L sum
over L for unpadded sequences; with batching, padding tokens are not part of the sample and must
not move its semantic summary. W_proj and W_gate are linear layers with bias; W_s and W_g are
bias-free projection matrices as in the paper.

pi-style (cfg.num_layers = N > 1): F_geo is projected once and shared; every fused layer i has
its own gate network (W_gate, W_s, W_g) applied to H^(i); unfused layers (sparse fusion, see
FusionConfig.sparse_k) pass H^(i) through alone.

`GatedFusion.gate_pin` is a test-time ablation (never saved, default None = the learned gate):
1.0 pins g to 1 (f_j = W_s s, the fused tokens carry no geometry), 0.0 pins it to 0
(f_j = W_g F_geo_j, geometry only, no semantic blend).
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from .base import Conditioning, FusionConfig, FusionScheme, extend_mask, masked_mean, mllm_layers, register_fusion


class GateNet(nn.Module):
    """One gating network: (s [B, 1, D], F_geo [B, N, D]) -> F_fused [B, N, D]."""

    def __init__(self, d: int) -> None:
        super().__init__()
        self.w_gate = nn.Linear(2 * d, d)
        self.w_s = nn.Linear(d, d, bias=False)
        self.w_g = nn.Linear(d, d, bias=False)

    def forward(self, s: Tensor, f_geo: Tensor, pin: float | None = None) -> Tensor:
        if pin is None:
            s_b = s.expand(-1, f_geo.shape[1], -1)  # [B, N, D]
            g = self.w_gate(torch.cat([s_b, f_geo], dim=-1)).sigmoid()  # [B, N, D]
        else:
            g = torch.full_like(f_geo, pin)  # [B, N, D]
        # W_s s is the same for every position j: project once, then broadcast
        return g * self.w_s(s) + (1.0 - g) * self.w_g(f_geo)  # [B, N, D]


@register_fusion("gated")
class GatedFusion(FusionScheme):
    GATE_PINS = (0.0, 1.0)

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.w_proj = nn.Linear(cfg.d_vggt, cfg.d_model)
        self.fused = cfg.fused_layers()
        self.gates = nn.ModuleDict({str(i): GateNet(cfg.d_model) for i in self.fused})
        self._gate_pin: float | None = None

    @property
    def gate_pin(self) -> float | None:
        return self._gate_pin

    @gate_pin.setter
    def gate_pin(self, value: float | None) -> None:
        if value is not None and float(value) not in self.GATE_PINS:
            raise ValueError(f"GatedFusion.gate_pin must be None or one of {self.GATE_PINS}, got {value!r}")
        self._gate_pin = None if value is None else float(value)

    def project(self, geo: Tensor) -> Tensor:
        return self.w_proj(self.require_geo(geo))  # [B, N, D]

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        layers, mask = mllm_layers(out, self.cfg.num_layers)
        f_geo = self.project(geo)  # [B, N, D], shared by all layers
        tokens, masks = [], []
        for i, h in enumerate(layers):
            key = str(i)
            if key not in self.gates:
                tokens.append(h)
                masks.append(mask)
                continue
            s = masked_mean(h, mask)  # [B, 1, D]
            f_fused = self.gates[key](s, f_geo.to(h.dtype), self._gate_pin)  # [B, N, D]
            tokens.append(torch.cat([h, f_fused], dim=1))  # [B, L + N, D]
            masks.append(extend_mask(mask, f_fused.shape[1]))  # [B, L + N]
        return Conditioning(tokens, masks)
