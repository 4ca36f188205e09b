"""Per-dimension normalisation of states and actions; stats travel with the checkpoint (stats.json).

Default mode is `mean_std` (z-score): flow matching starts from N(0, I) noise, so targets of unit
scale per dimension match the prior. `min_max` maps [min, max] to [-1, 1] (GR00T's choice) for
datasets with heavy outliers. Dimensions with (near) zero spread are left centred but unscaled,
so a constant dimension (e.g. an unused joint) never divides by zero.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

MODES = ("mean_std", "min_max")
_EPS = 1e-6


class Normalizer(nn.Module):
    """x_norm = (x - offset) / scale, per last dimension. Buffers are non-persistent: the stats are
    stored in stats.json (human-readable, editable), not in model.safetensors."""

    def __init__(self, dim: int, mode: str = "mean_std") -> None:
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"unknown normalisation mode '{mode}'; choose from {MODES}")
        if dim < 1:
            raise ValueError(f"Normalizer dim must be >= 1, got {dim}")
        self.mode = mode
        self.dim = dim
        self.register_buffer("offset", torch.zeros(dim), persistent=False)
        self.register_buffer("scale", torch.ones(dim), persistent=False)
        self.fitted = False

    @torch.no_grad()
    def fit(self, data: Tensor, mask: Tensor | None = None) -> "Normalizer":
        """data [..., dim]; mask [...] (True = real sample) excludes padded steps."""
        x = data.reshape(-1, self.dim).double()  # [N, dim]
        if mask is not None:
            x = x[mask.reshape(-1).bool()]
        if x.shape[0] == 0:
            raise ValueError("Normalizer.fit got no (unmasked) samples")
        if self.mode == "mean_std":
            offset, spread = x.mean(0), x.std(0, unbiased=False)
        else:
            lo, hi = x.min(0).values, x.max(0).values
            offset, spread = (hi + lo) / 2, (hi - lo) / 2
        spread = torch.where(spread > _EPS, spread, torch.ones_like(spread))
        self.offset.copy_(offset.float())
        self.scale.copy_(spread.float())
        self.fitted = True
        return self

    def normalize(self, x: Tensor) -> Tensor:
        self._check(x)
        return (x - self.offset.to(x.dtype)) / self.scale.to(x.dtype)

    def unnormalize(self, x: Tensor) -> Tensor:
        self._check(x)
        return x * self.scale.to(x.dtype) + self.offset.to(x.dtype)

    def _check(self, x: Tensor) -> None:
        if x.shape[-1] != self.dim:
            raise ValueError(f"Normalizer expects last dim {self.dim}, got shape {tuple(x.shape)}")

    def state(self) -> dict[str, Any]:
        return {"mode": self.mode, "offset": self.offset.tolist(), "scale": self.scale.tolist(),
                "fitted": self.fitted}

    def load_state(self, st: dict[str, Any], name: str = "normalizer") -> None:
        try:
            mode, offset, scale = st["mode"], st["offset"], st["scale"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{name} stats need keys mode/offset/scale, got {st!r}") from exc
        if mode != self.mode or len(offset) != self.dim or len(scale) != self.dim:
            raise ValueError(
                f"{name} stats (mode={mode}, dim={len(offset)}) do not match the policy "
                f"(mode={self.mode}, dim={self.dim})"
            )
        if any(s <= 0 for s in scale):
            raise ValueError(f"{name} stats have a non-positive scale: {scale}")
        self.offset.copy_(torch.tensor(offset, dtype=torch.float32))
        self.scale.copy_(torch.tensor(scale, dtype=torch.float32))
        self.fitted = bool(st.get("fitted", True))
