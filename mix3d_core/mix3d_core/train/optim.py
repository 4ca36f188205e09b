"""AdamW with two learning rates (MLLM vs action expert + fusion) and warm-up + cosine schedule.

The schedule is a pure function of the step, applied through ``LambdaLR``; resuming restores
``last_epoch`` so the LR continues exactly where it stopped.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch
from torch import nn

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ParamGroups:
    mllm: list[nn.Parameter]
    expert: list[nn.Parameter]         # action expert + fusion + every other trainable part
    frozen: int                        # number of parameters left out (requires_grad False)

    def counts(self) -> dict[str, int]:
        return {"mllm": sum(p.numel() for p in self.mllm),
                "expert_fusion": sum(p.numel() for p in self.expert),
                "frozen": self.frozen}


def split_param_groups(policy: nn.Module) -> ParamGroups:
    """Trainable parameters of `policy`, split by ``policy.mllm`` membership.

    VGGT (``policy.vggt``) is frozen by the policy; any of its parameters that still require grad
    is an error here, since the recipe trains with a frozen geometry encoder.
    """
    vggt = getattr(policy, "vggt", None)
    if isinstance(vggt, nn.Module):
        leaked = [n for n, p in vggt.named_parameters() if p.requires_grad]
        if leaked:
            raise ValueError(f"policy.vggt must be frozen for training, but {leaked[0]} "
                             f"(and {len(leaked) - 1} more) require grad")
    mllm = getattr(policy, "mllm", None)
    mllm_ids = {id(p) for p in mllm.parameters()} if isinstance(mllm, nn.Module) else set()
    groups: dict[str, list[nn.Parameter]] = {"mllm": [], "expert": []}
    frozen = 0
    for p in policy.parameters():
        if not p.requires_grad:
            frozen += p.numel()
            continue
        groups["mllm" if id(p) in mllm_ids else "expert"].append(p)
    if not groups["mllm"] and not groups["expert"]:
        raise ValueError(f"{type(policy).__name__} has no trainable parameters")
    return ParamGroups(groups["mllm"], groups["expert"], frozen)


def build_optimizer(policy: nn.Module, *, lr_mllm: float, lr_expert: float,
                    weight_decay: float, betas: tuple, eps: float) -> torch.optim.AdamW:
    pg = split_param_groups(policy)
    counts = pg.counts()
    logger.info("optimizer groups: mllm %d params @ %.2e, expert+fusion %d params @ %.2e, frozen %d",
                counts["mllm"], lr_mllm, counts["expert_fusion"], lr_expert, counts["frozen"])
    groups = []
    # Biases and norm scales (1-D) are not decayed, the usual transformer AdamW practice.
    for name, params, lr in (("mllm", pg.mllm, lr_mllm), ("expert", pg.expert, lr_expert)):
        decay = [p for p in params if p.ndim >= 2]
        no_decay = [p for p in params if p.ndim < 2]
        if decay:
            groups.append({"params": decay, "lr": lr, "weight_decay": weight_decay, "name": name})
        if no_decay:
            groups.append({"params": no_decay, "lr": lr, "weight_decay": 0.0, "name": f"{name}_nd"})
    return torch.optim.AdamW(groups, betas=tuple(betas), eps=eps)


def warmup_cosine(step: int, *, warmup_steps: int, total_steps: int, min_ratio: float) -> float:
    """LR multiplier: linear 0 -> 1 over warm-up, then cosine 1 -> `min_ratio` at `total_steps`."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, max(0.0, (step - warmup_steps) / span))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(optimizer: torch.optim.Optimizer, *, warmup_steps: int, total_steps: int,
                    min_ratio: float) -> torch.optim.lr_scheduler.LambdaLR:
    def fn(step: int) -> float:
        return warmup_cosine(step, warmup_steps=warmup_steps, total_steps=total_steps,
                             min_ratio=min_ratio)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, fn)


def group_lrs(optimizer: torch.optim.Optimizer) -> dict[str, float]:
    """Current LR per named group (``mllm``/``expert``; no-decay twins share the LR)."""
    out: dict[str, float] = {}
    for g in optimizer.param_groups:
        out.setdefault(g.get("name", "group").removesuffix("_nd"), float(g["lr"]))
    return out
