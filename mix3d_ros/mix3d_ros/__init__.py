"""mix3d_ros: thin ROS 2 nodes over mix3d_core."""
