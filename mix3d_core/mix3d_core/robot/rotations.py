"""The rotation convention of the end-effector actions: ROS roll-pitch-yaw.

One definition for everyone who turns the policy's (droll, dpitch, dyaw) into a rotation: the
sim's native controller and the joint-space adapter (which must agree, or the same chunk would
turn the gripper differently on the two robot sides).
"""
from __future__ import annotations

import numpy as np


def rpy_to_mat(rpy) -> np.ndarray:
    """Roll-pitch-yaw as in ROS, R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (fixed axes x, y, z) [3, 3]."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
