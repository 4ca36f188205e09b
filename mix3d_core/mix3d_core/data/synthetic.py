"""Synthetic episodes (deterministic images, states, actions) for tests, benchmarks and demos.

The frames are smooth gradients that change with the step, so lossy video round trips can be
compared with a tolerance; they are written through the same ``EpisodeBagWriter`` path as real
episodes. Any embodiment: the state and action widths, joint and action names are its (default
the WidowX, seen through the cameras asked for).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mix3d_core import contract
from mix3d_core.contract import WIDOWX, Embodiment
from mix3d_core.data.bag_writer import BagWriterConfig, EpisodeBagWriter

JOINT_NAMES = contract.JOINT_NAMES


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


def state(step: int, dim: int = 8) -> np.ndarray:
    return np.linspace(0.0, 0.7, dim) + 0.01 * step


def action(step: int, dim: int = 7) -> np.ndarray:
    if dim == 7:  # the WidowX's 7-D end-effector action: small deltas and an open/closed gripper
        return np.array([0.01 * step, -0.02, 0.003 * step, 0.0, 0.1, -0.1, float(step % 2)])
    return np.linspace(-0.3, 0.3, dim) + 0.02 * step


def observation(step: int, cameras=contract.DEFAULT_CAMERAS, hw=(32, 32), dt=contract.CONTROL_DT,
                joint_names=JOINT_NAMES) -> SyntheticObservation:
    K = np.array([[hw[1], 0, hw[1] / 2], [0, hw[1], hw[0] / 2], [0, 0, 1]], dtype=np.float64)
    n = len(joint_names)
    return SyntheticObservation(
        images={c: frame(step, i, hw) for i, c in enumerate(cameras)},
        cameras={c: _Camera(K, hw[1], hw[0]) for c in cameras},
        joint_positions=state(step, n), joint_velocities=np.zeros(n), time=1.0 + step * dt, step=step,
        joint_names=list(joint_names))


def write_episode(out_dir: str | Path, episode_id: str, steps: int = 6, *, cameras=None,
                  hw=(32, 32), task="pick_cube", instruction="pick up the red cube", seed=0,
                  success=True, cfg: BagWriterConfig | None = None, embodiment: Embodiment | None = None) -> Path:
    """One episode: START, then per step observation + length-1 expert action chunk, END.
    `cameras` default to the embodiment's (the WidowX's); other cameras make the WidowX seen
    through them. The state is every joint's position (what the synthetic layouts are)."""
    emb = embodiment or WIDOWX
    if cameras is None:
        cameras = emb.camera_names
    elif tuple(cameras) != emb.camera_names and cameras:
        emb = emb.with_cameras(cameras)
    dt = emb.control_dt
    with EpisodeBagWriter(out_dir, episode_id, cfg, embodiment=emb) as w:
        t0 = int(1e9)
        w.start_episode(t0 - 1, task=task, instruction=instruction, seed=seed)
        for s in range(steps):
            obs = observation(s, cameras, hw, dt, emb.joint_names)
            t = w.write_observation(obs)
            w.write_action_chunk(action(s, emb.action_dim), t)
        w.end_episode(t0 + steps * int(round(dt * 1e9)), success=success, steps=steps)
    return w.path
