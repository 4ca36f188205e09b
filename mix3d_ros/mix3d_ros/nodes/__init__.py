"""The rclpy nodes (``ros2 run mix3d_ros <name>_node``) and the helpers only nodes use."""
