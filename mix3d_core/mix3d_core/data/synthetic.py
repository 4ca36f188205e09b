"""Synthetic episodes (deterministic images, states, actions) for tests, benchmarks and demos.

The frames are smooth gradients that change with the step, so lossy video round trips can be
compared with a tolerance; they are written through the same ``EpisodeBagWriter`` path as real
episodes.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mix3d_core import contract
from mix3d_core.data.bag_writer import BagWriterConfig, EpisodeBagWriter

JOINT_NAMES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate",
               "left_finger", "right_finger")


@dataclass
class _Camera:
    K: np.ndarray
    width: int
    height: int


@dataclass
class SyntheticObservation:
    images: dict[str, np.ndarray]
    cameras: dict[str, _Camera]
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    time: float
    step: int
    joint_names: list[str] = field(default_factory=lambda: list(JOINT_NAMES))


def frame(step: int, cam: int, hw: tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, 3] smooth image unique to (step, camera)."""
    H, W = hw
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    r = (x / max(W - 1, 1)) * 200 + 20 * cam
    g = (y / max(H - 1, 1)) * 200
    b = np.full_like(x, (step * 17 + cam * 60) % 200)
    return np.stack([r, g, b], axis=-1).clip(0, 255).astype(np.uint8)


def state(step: int) -> np.ndarray:
    return np.linspace(0.0, 0.7, 8) + 0.01 * step


def action(step: int) -> np.ndarray:
    return np.array([0.01 * step, -0.02, 0.003 * step, 0.0, 0.1, -0.1, float(step % 2)])


def observation(step: int, cameras=contract.DEFAULT_CAMERAS, hw=(32, 32), dt=contract.CONTROL_DT) -> SyntheticObservation:
    K = np.array([[hw[1], 0, hw[1] / 2], [0, hw[1], hw[0] / 2], [0, 0, 1]], dtype=np.float64)
    return SyntheticObservation(
        images={c: frame(step, i, hw) for i, c in enumerate(cameras)},
        cameras={c: _Camera(K, hw[1], hw[0]) for c in cameras},
        joint_positions=state(step), joint_velocities=np.zeros(8), time=1.0 + step * dt, step=step)


def write_episode(out_dir: str | Path, episode_id: str, steps: int = 6, *, cameras=contract.DEFAULT_CAMERAS,
                  hw=(32, 32), task="pick_cube", instruction="pick up the red cube", seed=0,
                  success=True, cfg: BagWriterConfig | None = None) -> Path:
    """One episode: START, then per step observation + length-1 expert action chunk, END."""
    with EpisodeBagWriter(out_dir, episode_id, cfg) as w:
        t0 = int(1e9)
        w.start_episode(t0 - 1, task=task, instruction=instruction, seed=seed)
        for s in range(steps):
            obs = observation(s, cameras, hw)
            t = w.write_observation(obs)
            w.write_action_chunk(action(s), t)
        w.end_episode(t0 + steps * int(contract.CONTROL_DT * 1e9), success=success, steps=steps)
    return w.path
