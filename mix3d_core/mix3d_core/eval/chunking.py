"""How a policy's action chunks are turned into one action per control step.

Two execution modes (the paper is silent on this; both are standard for chunked policies):

- ``open_loop``: execute the first ``k`` of the chunk's T actions, then re-plan from a fresh
  observation. k = T is pure open loop, k = 1 re-plans every step.
- ``ensemble``: re-plan every step and average, for the current step, every chunk that still
  covers it, with ACT-style weights w_i = exp(-m * i) where i = 0 is the oldest prediction
  (older chunks weigh more, which smooths the trajectory).

Default: ``open_loop`` with k = T // 2. It halves the number of policy calls relative to
re-planning every step (latency is the binding cost on CPU and on the robot), still closes the
loop at least twice per chunk, and avoids ensembling's averaging of the binary gripper command,
which delays grasps by a few steps. A checkpoint may carry its own tuned k
(`ActionExpertConfig.execute_steps`, set by `mix3d set-sampling`); the evaluation and demo entry
points apply it through `ExecutionConfig.with_default_steps`, and an explicit k wins over it.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

MODES = ("open_loop", "ensemble")


@dataclass(frozen=True)
class ExecutionConfig:
    mode: str = "open_loop"
    execute_steps: int | None = None   # k for open_loop; None = T // 2
    ensemble_decay: float = 0.1        # m for ensemble

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"execution mode must be one of {MODES}, got {self.mode!r}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1, got {self.execute_steps}")
        if self.ensemble_decay < 0:
            raise ValueError(f"ensemble_decay must be >= 0, got {self.ensemble_decay}")

    def with_default_steps(self, default: int | None) -> "ExecutionConfig":
        """This config with k taken from `default` (a checkpoint's `expert.execute_steps`) when
        none was given; an explicit k, a default of None, or ensemble mode (which re-plans every
        step) leaves it as it is."""
        if self.execute_steps is not None or default is None or self.mode != "open_loop":
            return self
        return replace(self, execute_steps=int(default))


class ChunkExecutor:
    """Feeds one action per control step from the chunks a policy produces."""

    def __init__(self, cfg: ExecutionConfig, horizon: int) -> None:
        if horizon < 1:
            raise ValueError(f"chunk horizon must be >= 1, got {horizon}")
        self.cfg = cfg
        self.horizon = horizon
        k = cfg.execute_steps if cfg.execute_steps is not None else max(1, horizon // 2)
        self.k = min(k, horizon)
        self.reset()

    def reset(self) -> None:
        self._chunks: list[tuple[int, np.ndarray]] = []  # (start step, [T, d_a])

    def needs_plan(self, step: int) -> bool:
        if self.cfg.mode == "ensemble" or not self._chunks:
            return True
        start, _ = self._chunks[-1]
        return step - start >= self.k

    def add(self, step: int, chunk: np.ndarray) -> None:
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[0] < 1:
            raise ValueError(f"a chunk must be [T, d_a], got {chunk.shape}")
        if self.cfg.mode == "open_loop":
            self._chunks = [(step, chunk)]
        else:
            self._chunks.append((step, chunk))
            self._chunks = [(s, c) for s, c in self._chunks if step - s < len(c)]

    def action(self, step: int) -> np.ndarray:
        live = [(s, c) for s, c in self._chunks if 0 <= step - s < len(c)]
        if not live:
            raise RuntimeError(f"no chunk covers step {step}; call add() first")
        if self.cfg.mode == "open_loop":
            s, c = live[-1]
            return c[step - s]
        preds = np.stack([c[step - s] for s, c in live])           # [n, d_a], oldest first
        w = np.exp(-self.cfg.ensemble_decay * np.arange(len(preds)))
        return (w[:, None] * preds).sum(0) / w.sum()
