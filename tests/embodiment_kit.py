"""An SO-101-like arm for the embodiment tests (core and ROS): 6 joints (the gripper one of them),
joint-position actions named as the joints, two 640x480 cameras, 30 Hz. Not a robot this project
drives: it is the second embodiment that shows nothing assumes the WidowX."""
from __future__ import annotations

from mix3d_core.contract import ActionSpace, CameraSpec, Embodiment, JointSpec, StateField

SO101_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
_LIMITS = ((-1.92, 1.92), (-1.75, 1.75), (-1.69, 1.69), (-1.66, 1.66), (-2.74, 2.84), (-0.17, 1.75))

SO101_LIKE = Embodiment(
    name="so101_like",
    joints=tuple(JointSpec(n, lo, hi, 6.0) for n, (lo, hi) in zip(SO101_JOINTS, _LIMITS)),
    state=tuple(StateField(n) for n in SO101_JOINTS),
    action=ActionSpace("joint_pos", SO101_JOINTS, SO101_JOINTS, False, (1.0,) * 6,
                       tuple(lo for lo, _ in _LIMITS), tuple(hi for _, hi in _LIMITS)),
    cameras=(CameraSpec("front", 640, 480), CameraSpec("wrist", 640, 480)),
    reference_camera="front", control_hz=30.0, gripper_joints=("gripper",))
