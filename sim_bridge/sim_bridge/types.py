"""Plain-Python data types at the robot boundary (docs/interfaces.md), shared by sim, real robot and fakes."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

# joint and action names are the robot-boundary contract's (mix3d_core.contract.topics)
from mix3d_core.contract import ARM_JOINT_NAMES, EE_ACTION_NAMES, FINGER_JOINT_NAMES, JOINT_NAMES  # noqa: F401


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera: intrinsics K [3, 3] and pose T_world_cam [4, 4] in the OpenCV convention
    (x right, y down, z forward), so a world point p maps to pixels by K @ (T_world_cam^-1 p)."""

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray

    def __post_init__(self) -> None:
        if np.shape(self.K) != (3, 3):
            raise ValueError(f"CameraModel.K must be [3, 3], got {np.shape(self.K)}")
        if np.shape(self.T_world_cam) != (4, 4):
            raise ValueError(f"CameraModel.T_world_cam must be [4, 4], got {np.shape(self.T_world_cam)}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CameraModel size must be positive, got {self.width}x{self.height}")


@dataclass
class Observation:
    """One robot observation; images uint8 [H, W, 3] RGB, depth float32 [H, W] metres (z-depth)."""

    images: dict[str, np.ndarray]
    depth: dict[str, np.ndarray]
    cameras: dict[str, CameraModel]
    joint_names: list[str]
    joint_positions: np.ndarray  # [8] float64
    joint_velocities: np.ndarray  # [8] float64
    ee_pose: np.ndarray  # [7] xyz + quaternion wxyz of the gripper site, world frame
    time: float
    step: int
    extras: dict[str, object] = field(default_factory=dict)


class StepResult(NamedTuple):
    """What `step` returns; unpacks as `obs, success, done = env.step(action)`."""

    observation: Observation
    success: bool
    done: bool


@runtime_checkable
class RobotInterface(Protocol):
    """What the policy side needs from a robot: the sim, a real-robot adapter and test fakes."""

    @property
    def joint_names(self) -> list[str]: ...

    @property
    def instruction(self) -> str: ...

    def reset(self, task: str | None = None, seed: int = 0) -> Observation: ...

    def step(self, action: np.ndarray) -> StepResult: ...

    def close(self) -> None: ...
