"""`Conditioning`: what a fusion scheme hands the action expert (the expert's input type).

It lives in `models/` because the expert (models/action_expert.py) consumes it and `models/`
must not import the fusion package above it; `mix3d_core.fusion` re-exports it for the schemes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Conditioning:
    """What the action expert cross-attends.

    tokens: one `[B, L', D]` entry (GR00T-style: every DiT block attends it) or one per DiT
            block (pi-style). mask: same length, `[B, L']` bool, True = real token.
    extra / extra_mask: optional second cross-attention context `[B, N, D]` (AE-Fusion), attended
            by a parallel cross-attention whose output the expert sums with the main one.
            extra_mask None = every extra token is real.
    """

    tokens: list[Tensor]
    mask: list[Tensor]
    extra: Tensor | None = None
    extra_mask: Tensor | None = None

    def __post_init__(self) -> None:
        if not self.tokens:
            raise ValueError("Conditioning.tokens must hold at least one tensor")
        if len(self.tokens) != len(self.mask):
            raise ValueError(
                f"Conditioning has {len(self.tokens)} token tensors but {len(self.mask)} masks"
            )
        for i, (t, m) in enumerate(zip(self.tokens, self.mask)):
            if t.dim() != 3 or m.shape != t.shape[:2]:
                raise ValueError(
                    f"Conditioning entry {i}: tokens {tuple(t.shape)} need [B, L, D] and mask "
                    f"[B, L], got mask {tuple(m.shape)}"
                )
        if self.extra_mask is not None and self.extra is None:
            raise ValueError("Conditioning.extra_mask given without extra")

    def with_extra(self, tokens: Tensor) -> "Conditioning":
        """This conditioning with `tokens` [B, N, D] (all real) appended to its extra context."""
        if self.extra is None:
            return Conditioning(self.tokens, self.mask, tokens, None)
        mask = None
        if self.extra_mask is not None:
            ones = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
            mask = torch.cat([self.extra_mask, ones], dim=1)
        return Conditioning(self.tokens, self.mask, torch.cat([self.extra, tokens.to(self.extra.dtype)], dim=1), mask)

    @property
    def batch_size(self) -> int:
        return self.tokens[0].shape[0]

    def to(self, device: torch.device | str) -> "Conditioning":
        move = lambda t: None if t is None else t.to(device)  # noqa: E731
        return Conditioning(
            [t.to(device) for t in self.tokens],
            [m.to(device) for m in self.mask],
            move(self.extra),
            move(self.extra_mask),
        )

    def detach(self) -> "Conditioning":
        cut = lambda t: None if t is None else t.detach()  # noqa: E731
        return Conditioning(
            [t.detach() for t in self.tokens], list(self.mask), cut(self.extra), self.extra_mask
        )
