"""The robot side of the boundary, ROS-free and robot-free: the safety layer every executor of
action chunks applies (the sim's native mode and the joint-space adapter alike). The adapter's
kinematics need a robot model (MuJoCo, mink), so they live with it in mix3d_ros."""
from .safety import SAFETY_COUNTERS, SAFETY_PARAMS, SafetyFilter, SafetyLimits

__all__ = ["SAFETY_COUNTERS", "SAFETY_PARAMS", "SafetyFilter", "SafetyLimits"]
