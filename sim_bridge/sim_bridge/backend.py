"""The MuJoCo sim as a mix3d environment: the factory registered as "mujoco" in the
`mix3d.environments` entry-point group (sim_bridge/setup.py), found by `mix3d_core.envs`."""
from __future__ import annotations

from collections.abc import Sequence


class MujocoBackend:
    """`mix3d_core.envs.EnvironmentBackend` for `SimEnv`: its tasks and configured envs."""

    name = "mujoco"

    def tasks(self) -> dict[str, str]:
        """Task id -> instruction, in `sim_bridge.tasks.TASKS` order."""
        from .tasks import TASKS

        return {tid: spec.instruction for tid, spec in TASKS.items()}

    def make(self, *, image_size: int | None = None, cameras: Sequence[str] | None = None,
             render: bool = True, render_depth: bool = True, max_steps: int | None = None,
             terminate_on_success: bool = True):
        """A `SimEnv`; None keeps `SimConfig`'s default (224 px, both cameras, 60 steps)."""
        from .config import SimConfig
        from .env import SimEnv

        kw: dict = {"render": render, "render_depth": render_depth, "terminate_on_success": terminate_on_success}
        if image_size is not None:
            kw.update(image_width=image_size, image_height=image_size)
        if cameras is not None:
            kw["cameras"] = tuple(cameras)
        if max_steps is not None:
            kw["max_steps"] = max_steps
        return SimEnv(SimConfig(**kw))
