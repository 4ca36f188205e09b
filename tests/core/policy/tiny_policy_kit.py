"""Shared tiny-policy helpers: the real tiny VGGT and tiny Qwen3-VL, 2 views at 112x112 (the
tiny preset runs 224 px; 112 keeps these CPU tests fast and exercises a non-default size)."""
from __future__ import annotations

import torch

from mix3d_core.policy import PolicyConfig, VLAPolicy

H = 4  # short action chunks keep CPU tests fast
INSTR = ["pick up the red cube", "open the top drawer"]


def make_policy(fusion: str = "gated", seed: int = 0, **kw) -> VLAPolicy:
    torch.manual_seed(seed)
    expert_kw = {"horizon": H, **kw.pop("expert_kw", {})}
    kw.setdefault("image_size", 112)
    return VLAPolicy(PolicyConfig.tiny(fusion=fusion, expert_kw=expert_kw, **kw))


def make_batch(seed: int = 0, b: int = 2, horizon: int = H) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "images": torch.rand(b, 2, 3, 112, 112, generator=g),
        "instruction": INSTR[:b],
        "state": torch.randn(b, 8, generator=g),
        "actions": torch.randn(b, horizon, 7, generator=g) * 0.1,
        "action_mask": torch.ones(b, horizon, dtype=torch.bool),
    }


def obs_of(batch: dict) -> dict:
    return {k: batch[k] for k in ("images", "instruction", "state")}


def optimizer(policy: VLAPolicy, lr: float = 1e-3) -> torch.optim.Optimizer:
    return torch.optim.AdamW(policy.trainable_parameters(), lr=lr, weight_decay=0.0)

