"""ros2 launch mix3d_ros sim_split.launch.py checkpoint:=DIR

Starts the processes of profile "sim_split" (config/sim_split.yaml, the same file `mix3d up sim_split`
reads) with the profile's parameters; `checkpoint` fills every node's checkpoint parameter.
"""
from mix3d_ros.graph.launch_profile import profile_launch_description


def generate_launch_description():
    return profile_launch_description("sim_split")
