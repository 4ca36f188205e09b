"""ros2 launch support: one LaunchDescription per `mix3d up` profile, so the launch files under
`launch/` and `mix3d up` start the same processes with the same parameters (config/<profile>.yaml).

Imports `launch`/`launch_ros` only when called: they exist on ROS installs, not in the pip wheels.
Nodes get the profile's CPU budget (threads parameter + thread environment) and launch's own
`respawn` with the profile's first delay (launch has no back-off; `mix3d up` doubles it).
"""
from __future__ import annotations

import logging


def profile_launch_description(profile_name: str):
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from mix3d_ros.graph.launcher import load_profile

    def _nodes(context, *args, **kwargs):
        checkpoint = LaunchConfiguration("checkpoint").perform(context) or None
        profile = load_profile(profile_name, checkpoint=checkpoint)
        logging.getLogger("mix3d_ros.launch").info("%s", profile.budget_line())
        return [Node(package=p.package, executable=p.executable, name=p.name, parameters=[p.params],
                     output="screen", emulate_tty=True, additional_env=p.env, respawn=p.respawn,
                     respawn_delay=profile.respawn.delay_s) for p in profile.processes]

    return LaunchDescription([
        DeclareLaunchArgument("checkpoint", default_value="", description="policy checkpoint directory"),
        OpaqueFunction(function=_nodes),
    ])
