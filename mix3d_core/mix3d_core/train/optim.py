"""AdamW with named learning-rate groups and a warm-up + cosine schedule, for every training loop.

The policy trainer uses two groups (MLLM vs action expert + fusion) and a schedule that is a pure
function of the step, applied through ``LambdaLR``; resuming restores ``last_epoch`` so the LR
continues exactly where it stopped. The pretraining loops (`mix3d_core.pretrain`) use one group
and `ProgressLR`: the same cosine driven by a progress fraction, because a time-budgeted run does
not know its step count in advance.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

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
    return build_adamw((("mllm", pg.mllm, lr_mllm), ("expert", pg.expert, lr_expert)),
                       weight_decay=weight_decay, betas=betas, eps=eps)


def build_adamw(groups: Sequence[tuple[str, Sequence[nn.Parameter], float]], *, weight_decay: float,
                betas: tuple, eps: float, decay_1d: bool = False) -> torch.optim.AdamW:
    """AdamW over (name, parameters, lr) groups. Biases and norm scales (1-D) are not decayed, the
    usual transformer AdamW practice, unless `decay_1d` (then every parameter decays; the MLLM
    grounding recipe); the no-decay twin of group ``name`` is named ``name_nd``."""
    param_groups = []
    for name, params, lr in groups:
        params = list(params)
        decay = params if decay_1d else [p for p in params if p.ndim >= 2]
        no_decay = [] if decay_1d else [p for p in params if p.ndim < 2]
        if decay:
            param_groups.append({"params": decay, "lr": lr, "weight_decay": weight_decay, "name": name})
        if no_decay:
            param_groups.append({"params": no_decay, "lr": lr, "weight_decay": 0.0, "name": f"{name}_nd"})
    if not param_groups:
        raise ValueError(f"build_adamw: no parameters in groups {[g[0] for g in groups]}")
    return torch.optim.AdamW(param_groups, betas=tuple(betas), eps=eps)


def cosine_anneal(progress: float, min_ratio: float) -> float:
    """Cosine 1 -> `min_ratio` as `progress` goes 0 -> 1 (clamped)."""
    progress = min(1.0, max(0.0, progress))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def warmup_cosine(step: int, *, warmup_steps: int, total_steps: int, min_ratio: float) -> float:
    """LR multiplier: linear 0 -> 1 over warm-up, then cosine 1 -> `min_ratio` at `total_steps`."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    return cosine_anneal((step - warmup_steps) / span, min_ratio)


def warmup_cosine_fraction(progress: float, *, warmup_frac: float, min_ratio: float = 0.0,
                           warmup_floor: float = 1e-3) -> float:
    """`warmup_cosine` on a run fraction: linear warm-up over the first `warmup_frac` of the run
    (never below `warmup_floor`, so the first step moves), then cosine to `min_ratio` at 1."""
    p = min(max(progress, 0.0), 1.0)
    if warmup_frac > 0 and p < warmup_frac:
        return max(p / warmup_frac, warmup_floor)
    return cosine_anneal((p - warmup_frac) / (1.0 - warmup_frac), min_ratio)


class ProgressLR:
    """Sets every group's LR to its initial LR x `warmup_cosine_fraction(progress)`; the caller
    passes the progress (steps done or wall time used, whichever is further along, so a run cut
    short by its time budget still ends annealed)."""

    def __init__(self, optimizer: torch.optim.Optimizer, *, warmup_frac: float, min_ratio: float = 0.0) -> None:
        if not 0 <= warmup_frac < 1:
            raise ValueError(f"ProgressLR: warmup_frac must be in [0, 1), got {warmup_frac}")
        self.optimizer, self.warmup_frac, self.min_ratio = optimizer, warmup_frac, min_ratio
        self.base_lrs = [float(g["lr"]) for g in optimizer.param_groups]

    def set_progress(self, progress: float) -> float:
        """Applies the LR for `progress` in [0, 1]; returns the multiplier."""
        factor = warmup_cosine_fraction(progress, warmup_frac=self.warmup_frac, min_ratio=self.min_ratio)
        for group, base in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = base * factor
        return factor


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
