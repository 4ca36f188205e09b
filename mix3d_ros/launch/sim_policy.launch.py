"""ros2 launch mix3d_ros sim_policy.launch.py checkpoint:=DIR

Starts the processes of profile "sim_policy" (config/sim_policy.yaml, the same file `mix3d up sim_policy`
reads) with the profile's parameters; `checkpoint` fills every node's checkpoint parameter.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PROFILE = "sim_policy"


def _nodes(context, *args, **kwargs):
    from mix3d_ros.launcher import load_profile

    checkpoint = LaunchConfiguration("checkpoint").perform(context) or None
    profile = load_profile(PROFILE, checkpoint=checkpoint)
    return [Node(package=p.package, executable=p.executable, name=p.name, parameters=[p.params],
                 output="screen", emulate_tty=True) for p in profile.processes]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("checkpoint", default_value="", description="policy checkpoint directory"),
        OpaqueFunction(function=_nodes),
    ])
