"""Front ends of the ``mix3d`` verbs that need ROS (``mix3d.verbs`` entry points in setup.py).

A verb module parses arguments only; rclpy and the code it runs load when the verb runs, so
``mix3d --help`` starts without ROS."""
