"""The ROS side of sim_bridge: ``sim_node`` puts ``SimEnv`` behind the robot-boundary topics.

The only place in sim_bridge that imports rclpy (tests/test_architecture.py enforces it); the
sim itself (env, controller, tasks, expert, chunk executor) runs without ROS."""
