"""ros2 launch support: one LaunchDescription per `mix3d up` profile, so the launch files under
`launch/` and `mix3d up` start the same processes with the same parameters (config/<profile>.yaml).

Imports `launch`/`launch_ros` only when called: they exist on ROS installs, not in the pip wheels.
"""
from __future__ import annotations


def profile_launch_description(profile_name: str):
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from mix3d_ros.launcher import load_profile

    def _nodes(context, *args, **kwargs):
        checkpoint = LaunchConfiguration("checkpoint").perform(context) or None
        profile = load_profile(profile_name, checkpoint=checkpoint)
        return [Node(package=p.package, executable=p.executable, name=p.name, parameters=[p.params],
                     output="screen", emulate_tty=True) for p in profile.processes]

    return LaunchDescription([
        DeclareLaunchArgument("checkpoint", default_value="", description="policy checkpoint directory"),
        OpaqueFunction(function=_nodes),
    ])
