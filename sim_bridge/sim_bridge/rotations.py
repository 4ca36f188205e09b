"""Small rotation helpers (roll-pitch-yaw as in ROS: R = Rz(yaw) @ Ry(pitch) @ Rx(roll))."""
from __future__ import annotations

import mujoco
import numpy as np

# the action convention's one definition (the joint-space adapter uses it too)
from mix3d_core.robot.rotations import rpy_to_mat  # noqa: F401


def mat_to_rpy(R: np.ndarray) -> np.ndarray:
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if np.hypot(R[0, 0], R[1, 0]) < 1e-9:  # gimbal lock: put everything in yaw
        return np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def mat_to_rotvec(R: np.ndarray) -> np.ndarray:
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, mat_to_quat(R), 1.0)
    return v


def rotvec_to_mat(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, v / angle, angle)
    return quat_to_mat(q)


def yaw_to_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def top_down(yaw: float) -> np.ndarray:
    """Gripper orientation pointing straight down (site x = -z world) with fingers (site y) at `yaw`."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)
