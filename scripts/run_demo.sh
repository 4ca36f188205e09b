#!/usr/bin/env bash
# The README's main command. Sets up (idempotent), then runs the main job.
# Until the closed-loop evaluation exists, the main job is the ROS plumbing check: two processes
# exchange a mix3d_msgs/Tensor and a sensor_msgs/Image over loopback and compare payloads and stamps.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/bootstrap.sh
# shellcheck disable=SC1091
source scripts/env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST MUJOCO_GL=egl
exec mix3d plumbing-check "$@"
