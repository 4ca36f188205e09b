"""ros2 launch mix3d_ros sim_policy.launch.py checkpoint:=DIR

Starts the processes of profile "sim_policy" (config/sim_policy.yaml, the same file `mix3d up sim_policy`
reads) with the profile's parameters; `checkpoint` fills every node's checkpoint parameter.
"""
from mix3d_ros.graph.launch_profile import profile_launch_description


def generate_launch_description():
    return profile_launch_description("sim_policy")
