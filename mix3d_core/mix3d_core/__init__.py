"""mix3d_core: the ROS-free library of the mix3d VLA policy stack (no rclpy imports here)."""

__version__ = "0.1.0"
