"""Policies as the evaluator sees them: something that turns an observation into an action chunk.

`VLAPolicyAdapter` wraps a trained `VLAPolicy`; test and baseline adapters (e.g. one wrapping an
environment's scripted expert) implement the same two methods.
"""
from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ChunkPolicy(Protocol):
    horizon: int  # T, actions per chunk

    def reset(self, task: str, instruction: str, seed: int) -> None: ...

    def plan(self, obs) -> np.ndarray: ...  # [T, d_a] raw actions


def sampling_record(expert_cfg, num_steps: int | None = None, noise_scale: float | None = None) -> dict:
    """The flow sampler's settings an evaluation ran with (an override, else the checkpoint's
    `ActionExpertConfig`), for its report."""
    steps, scale = expert_cfg.sampling(num_steps, noise_scale)
    return {"num_steps": steps, "noise_scale": scale}


class VLAPolicyAdapter:
    """A `VLAPolicy` in closed loop: observation -> preprocessed batch of one -> `sample_actions`.

    Noise for the flow-matching sampler comes from a generator seeded per episode, so an
    evaluation is reproducible for a given (checkpoint, seed) pair in any execution path.
    """

    def __init__(self, policy, *, num_steps: int | None = None, noise_scale: float | None = None,
                 device: str = "cpu") -> None:
        import torch

        self.policy = policy.to(device).eval()
        self.device = device
        self.num_steps, self.noise_scale = num_steps, noise_scale  # None: the checkpoint's
        cfg = policy.config
        self.horizon = int(cfg.expert.horizon)
        self.execute_steps = cfg.expert.execute_steps  # the checkpoint's tuned k (None: the executor's T // 2)
        self.camera_names = tuple(cfg.camera_names)
        self.image_size = cfg.image_size
        self.action_dim = int(cfg.expert.action_dim)
        from mix3d_core.processor.state import StateAssembler

        # the state by the checkpoint's embodiment, by joint name (the sim reports its state as
        # recorded, so no limit check: a finger a hair past its range is the sim, not a fault)
        self.state = StateAssembler(cfg.embodiment, check_limits=False)
        self._gen = torch.Generator(device="cpu")
        self._instruction = ""
        self.latencies_s: list[float] = []

    def sampling(self) -> dict:
        return sampling_record(self.policy.config.expert, self.num_steps, self.noise_scale)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self._gen.manual_seed(int(seed))
        self._instruction = instruction

    def plan(self, obs) -> np.ndarray:
        import torch

        from mix3d_core.processor import policy_inputs

        state = self.state(obs.joint_names, obs.joint_positions, getattr(obs, "joint_velocities", None))
        batch = policy_inputs(obs.images, state, self._instruction, self.camera_names, self.image_size)
        batch = {k: v.to(self.device) if torch.is_tensor(v) else v for k, v in batch.items()}
        noise = torch.randn((1, self.horizon, self.action_dim), generator=self._gen).to(self.device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            chunk = self.policy.sample_actions(batch, num_steps=self.num_steps, noise=noise,
                                               noise_scale=self.noise_scale)
        self.latencies_s.append(time.perf_counter() - t0)
        return chunk[0].float().cpu().numpy()                                  # [T, d_a]


class ExpertChunkPolicy:
    """An environment's scripted expert (`Environment.scripted_expert()`, privileged object poses)
    as a one-action-per-chunk policy: the ceiling a learned policy is compared against."""

    horizon = 1

    def __init__(self, env) -> None:
        if not callable(getattr(env, "scripted_expert", None)):
            raise TypeError(f"{type(env).__name__} has no scripted_expert(): this environment offers no "
                            "expert to evaluate")
        self._expert = env.scripted_expert()

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self._expert.reset()

    def plan(self, obs) -> np.ndarray:
        return np.asarray(self._expert.act(obs), dtype=np.float64)[None]     # [1, d_a]
