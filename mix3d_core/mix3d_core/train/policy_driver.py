"""Policy-in-the-loop demonstrations (DAgger-style) for `mix3d collect --driver-policy`.

Random kicks (`perturb.py`) show the expert recovering from offsets of a size and direction the
policy does not choose. The errors that cost the tiny policy its grasps are its own: an approach
that ends a couple of centimetres off the object, in the same direction scene after scene. Here
the policy being improved drives the arm on a fraction of the steps, and the bag records the
expert's own action as the label at every step, so the data visits the states the policy's errors
lead to, each labelled with the expert's correction. This is DAgger's data aggregation (Ross,
Gordon and Bagnell, AISTATS 2011), whose mixing probability beta is here `1 - prob`.

The policy drives only where the expert allows a perturbation (`perturbable`: free moves, and
descents still well above their goal), for the reason kicks are limited there: the scripted expert
is a phase machine, and its labels stay right only while grasps and placements are its own. The
policy's chunks are planned every k steps from the live observation, whoever drove the steps in
between, as in a closed-loop evaluation, and executed whole (gripper included) when it drives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mix3d_core.eval.chunking import ChunkExecutor, ExecutionConfig


@dataclass(frozen=True)
class DriverConfig:
    """prob: chance that a step the expert allows is driven by the policy instead (0 = never,
    1 = every such step). execute_steps: k of the policy's chunks executed before it re-plans
    (None = the checkpoint's own, else T // 2, as `mix3d eval`)."""

    prob: float = 0.5
    execute_steps: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.prob <= 1.0:
            raise ValueError(f"driver probability must be in (0, 1], got {self.prob}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise ValueError(f"driver execute_steps must be >= 1, got {self.execute_steps}")

    def as_meta(self, name: str) -> dict[str, str]:
        return {"driver_policy": name, "driver_prob": f"{self.prob:g}"}


def driver_rng(seed: int) -> np.random.Generator:
    """Which steps the policy drives in the episode with this seed: a stream of its own, so the
    scene's randomness and the kicks' are untouched and a collection is reproducible."""
    return np.random.default_rng((int(seed), 0xDA66E2))


class PolicyDriver:
    """A `ChunkPolicy` (e.g. `VLAPolicyAdapter`) that takes over some of the expert's steps."""

    def __init__(self, policy, cfg: DriverConfig, name: str = "policy") -> None:
        self.policy, self.cfg, self.name = policy, cfg, name
        execution = ExecutionConfig(execute_steps=cfg.execute_steps)
        self.executor = ChunkExecutor(execution.with_default_steps(getattr(policy, "execute_steps", None)),
                                      policy.horizon)
        self._rng = driver_rng(0)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self.policy.reset(task, instruction, seed)
        self.executor.reset()
        self._rng = driver_rng(seed)

    def action(self, step: int, obs, label: np.ndarray, expert) -> tuple[np.ndarray, bool]:
        """(the action to execute [7], whether the policy drove) at control step `step`, for the
        expert's `label` [7]. An expert without `perturbable` is refused, as for kicks."""
        if not hasattr(expert, "perturbable"):
            raise ValueError(f"{type(expert).__name__} does not say where another driver may take over "
                             "(no `perturbable` property); collect it without --driver-policy")
        if self.executor.needs_plan(step):
            self.executor.add(step, self.policy.plan(obs))  # [T, d_a]
        own = self.executor.action(step)                   # [d_a]
        if not expert.perturbable or self._rng.uniform() >= self.cfg.prob:
            return label, False
        return np.asarray(own, dtype=float).copy(), True
