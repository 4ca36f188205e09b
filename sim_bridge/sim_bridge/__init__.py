"""sim_bridge: MuJoCo robot, tasks and scripted expert behind the mix3d robot boundary."""
