#!/usr/bin/env bash
# Source ROS and the mix3d overlay, then run the container's command.
set -e
source /opt/ros/jazzy/setup.bash
source /opt/mix3d/ros2_ws/install/setup.bash
exec "$@"
