"""The contract every VGGT fusion scheme implements, the conditioning it hands the action expert,
and the name -> class registry (`register_fusion`; the package's `build_fusion`, `fusion_scheme`
and `list_fusions` look schemes up once it has imported them all).

Call order inside the policy, per observation (see docs/interfaces.md):

    scheme.attach(mllm)                    # once, after construction (hooks / embedding changes)
    scheme.begin(geo)                      # before the MLLM forward (geo may be None)
    out = mllm.encode(images, instructions, num_layers=cfg.num_layers)
    cond = scheme.fuse(out, geo)           # after the MLLM forward -> Conditioning
    scheme.aux_losses()                    # training only: {"align": scalar, ...}

`geo` is the VGGT geometry tensor `[B, V*P, 2C]` (last aggregator layer, patch tokens only).
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Callable

import torch
from torch import Tensor, nn

# the expert's input type lives below both packages (models/ never imports fusion/); re-exported
# here because every scheme builds one
from mix3d_core.models.conditioning import Conditioning

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FusionConfig:
    """Knobs shared by all schemes; each scheme reads the ones it needs.

    d_model:      MLLM hidden size D (the conditioning width the action expert cross-attends).
    d_vggt:       VGGT token width 2C (frame-attention half ++ global-attention half).
    num_layers:   how many MLLM layers condition the expert: 1 = GR00T-style (every DiT block
                  attends the same H_cond), N > 1 = pi-style (DiT block i attends H_cond^(i) built
                  from the i-th of the last N MLLM layers).
    sparse_k:     pi-style sparse fusion depth (paper section 5.3 (c)): k = number of layers
                  *skipped* between two fused layers, so layer i (0-based over the N selected
                  layers) is fused iff i % (k + 1) == 0. k = 0 fuses every layer (full layer-wise
                  fusion); the unfused layers get H^(i) alone.
    num_heads:    heads of any attention a scheme owns (cross_attn, mid_layer, visual, ...).
    layer_index:  MLLM decoder layer a scheme hooks (mid_layer, spatial_forcing); None = middle.
    align_weight: weight of a scheme's auxiliary alignment loss in the total loss.
    max_geo_tokens: upper bound on V*P, for schemes that learn positional embeddings of VGGT
                  tokens (spatial_forcing).
    """

    d_model: int
    d_vggt: int
    num_layers: int = 1
    sparse_k: int = 0
    num_heads: int = 4
    layer_index: int | None = None
    align_weight: float = 0.5
    max_geo_tokens: int = 4096

    def __post_init__(self) -> None:
        for name in ("d_model", "d_vggt", "num_layers", "num_heads", "max_geo_tokens"):
            if getattr(self, name) < 1:
                raise ValueError(f"FusionConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.sparse_k < 0:
            raise ValueError(f"FusionConfig.sparse_k must be >= 0, got {self.sparse_k}")
        if self.d_model % self.num_heads:
            raise ValueError(
                f"FusionConfig.d_model ({self.d_model}) must be divisible by num_heads ({self.num_heads})"
            )
        if self.d_vggt % 2:
            raise ValueError(f"FusionConfig.d_vggt must be even (2C), got {self.d_vggt}")
        if self.align_weight < 0:
            raise ValueError(f"FusionConfig.align_weight must be >= 0, got {self.align_weight}")

    @property
    def pi_style(self) -> bool:
        return self.num_layers > 1

    def fused_layers(self) -> list[int]:
        """Indices (0-based over the selected layers) that receive 3D features."""
        return [i for i in range(self.num_layers) if i % (self.sparse_k + 1) == 0]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def mllm_layers(out: Any, num_layers: int) -> tuple[list[Tensor], Tensor]:
    """The MLLM hidden states the expert conditions on: `[out.hidden]` (GR00T-style) or the last
    `num_layers` of `out.layers` (pi-style), plus the shared `[B, L]` token mask."""
    if num_layers == 1:
        return [out.hidden], out.mask
    layers = list(out.layers)
    if len(layers) < num_layers:
        raise ValueError(
            f"fusion needs the last {num_layers} MLLM layers but the MLLM output has {len(layers)}"
        )
    return layers[-num_layers:], out.mask


def masked_mean(h: Tensor, mask: Tensor) -> Tensor:
    """Mean over the sequence of `h [B, L, D]` counting only tokens where `mask [B, L]` is True,
    so padding added by batching never shifts a sample's summary. -> `[B, 1, D]`."""
    w = mask.to(h.dtype).unsqueeze(-1)  # [B, L, 1]
    return (h * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)  # [B, 1, D]


def extend_mask(mask: Tensor, n: int) -> Tensor:
    """`[B, L]` -> `[B, L + n]`: the n appended fusion tokens are always real."""
    return torch.cat([mask, mask.new_ones(mask.shape[0], n)], dim=1)  # [B, L + n]


class FusionScheme(nn.Module):
    """Base of all fusion schemes. The defaults implement the base VLA (no 3D): no hooks, no aux
    losses, conditioning = the MLLM hidden states. Subclasses override what they change."""

    name: str = "base"
    # False for schemes that use VGGT only as a training signal (tokens3d, spatial_forcing) or
    # not at all (none): the policy then skips VGGT at inference.
    needs_vggt_at_inference: bool = True
    # False only for `none`: the policy then never runs VGGT, not even in training.
    needs_vggt_at_training: bool = True
    # True when fuse() fills Conditioning.extra (the expert then builds its parallel cross-attn)
    uses_extra_context: bool = False

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self._aux: dict[str, Tensor] = {}

    def attach(self, mllm: nn.Module) -> None:
        """Register hooks / embedding changes on the MLLM. Default: nothing."""

    def detach(self) -> None:
        """Remove every hook `attach` made. Default: nothing."""

    def begin(self, geo: Tensor | None) -> None:
        """Called before each MLLM forward with that observation's geometry (None when VGGT is
        skipped). Clears the aux losses of the previous forward."""
        self._aux = {}

    def fuse(self, out: Any, geo: Tensor | None) -> Conditioning:
        layers, mask = mllm_layers(out, self.cfg.num_layers)
        return Conditioning(layers, [mask] * len(layers))

    def aux_losses(self) -> dict[str, Tensor]:
        """Unweighted auxiliary losses of the last forward, e.g. {"align": scalar}."""
        return dict(self._aux)

    def aux_weights(self) -> dict[str, float]:
        """Weight of each aux loss in the total loss (the policy multiplies and sums)."""
        return {k: self.cfg.align_weight for k in self._aux}

    def require_geo(self, geo: Tensor | None) -> Tensor:
        if geo is None:
            raise ValueError(f"fusion scheme '{self.name}' needs VGGT features but got geo=None")
        if geo.dim() != 3 or geo.shape[-1] != self.cfg.d_vggt:
            raise ValueError(
                f"fusion scheme '{self.name}': geo must be [B, V*P, {self.cfg.d_vggt}], "
                f"got {tuple(geo.shape)}"
            )
        return geo


_REGISTRY: dict[str, type[FusionScheme]] = {}


def register_fusion(name: str) -> Callable[[type[FusionScheme]], type[FusionScheme]]:
    def deco(cls: type[FusionScheme]) -> type[FusionScheme]:
        if not issubclass(cls, FusionScheme):
            raise TypeError(f"register_fusion('{name}'): {cls.__name__} is not a FusionScheme")
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"fusion scheme '{name}' registered twice ({_REGISTRY[name].__name__}, {cls.__name__})")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


__all__ = [
    "Conditioning",
    "FusionConfig",
    "FusionScheme",
    "extend_mask",
    "masked_mean",
    "mllm_layers",
    "register_fusion",
]
