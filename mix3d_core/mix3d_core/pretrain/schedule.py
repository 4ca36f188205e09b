"""The step budget both pretraining loops share: at most `steps` optimizer steps and, with a time
budget, at most that much wall time; the LR (`train.optim.ProgressLR`, the trainer's warm-up +
cosine on a run fraction) follows whichever of the two is further along."""
from __future__ import annotations

import time

import torch

from mix3d_core.train.optim import ProgressLR


class StepBudget:
    def __init__(self, optimizer: torch.optim.Optimizer, *, steps: int, warmup_frac: float,
                 budget_s: float | None) -> None:
        if steps < 1:
            raise ValueError(f"StepBudget: steps must be >= 1, got {steps}")
        self.schedule = ProgressLR(optimizer, warmup_frac=warmup_frac)
        self.steps = steps
        self.budget_s = budget_s or None  # 0 and None both mean no budget
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def begin_step(self, step: int) -> float | None:
        """Before 1-based step `step`: None once the time budget is spent, else the LR multiplier
        it applied."""
        elapsed = self.elapsed()
        if self.budget_s is not None and elapsed >= self.budget_s:
            return None
        progress = max((step - 1) / self.steps, elapsed / self.budget_s if self.budget_s else 0.0)
        return self.schedule.set_progress(progress)


__all__ = ["StepBudget"]
