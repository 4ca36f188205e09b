"""One closed-loop episode: reset, then plan/execute chunks until success or the step limit."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .chunking import ChunkExecutor, ExecutionConfig


@dataclass
class EpisodeResult:
    task: str
    seed: int
    success: bool
    steps: int
    plan_latencies_s: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    frames: list[np.ndarray] = field(default_factory=list)  # [H, W, 3] uint8 when recorded

    def to_dict(self) -> dict:
        lat = self.plan_latencies_s
        return {"task": self.task, "seed": self.seed, "success": bool(self.success), "steps": self.steps,
                "mean_latency_ms": 1000 * float(np.mean(lat)) if lat else None, "wall_s": self.wall_s}


def run_episode(env, policy, task: str, seed: int, execution: ExecutionConfig, *,
                max_steps: int | None = None, video_camera: str | None = None) -> EpisodeResult:
    """Roll `policy` (a ChunkPolicy) out in `env` (a `mix3d_core.envs.Environment`) for one seeded episode."""
    t_start = time.perf_counter()
    obs = env.reset(task, seed)
    policy.reset(task, env.instruction, seed)
    executor = ChunkExecutor(execution, policy.horizon)
    result = EpisodeResult(task=task, seed=seed, success=False, steps=0)
    limit = max_steps if max_steps is not None else getattr(getattr(env, "config", None), "max_steps", 60)
    done = False
    while not done and result.steps < limit:
        if video_camera is not None:
            result.frames.append(obs.images[video_camera].copy())
        if executor.needs_plan(result.steps):
            t0 = time.perf_counter()
            executor.add(result.steps, policy.plan(obs))
            result.plan_latencies_s.append(time.perf_counter() - t0)
        obs, success, done = env.step(executor.action(result.steps))
        result.steps += 1
        result.success = result.success or bool(success)
    result.wall_s = time.perf_counter() - t_start
    return result
