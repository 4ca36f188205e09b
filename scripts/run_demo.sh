#!/usr/bin/env bash
# The README's main command. Sets up (idempotent), then runs the main job: the shipped policy
# (checkpoints/mix3d_tiny_gated) drives the sim robot through the live ROS graph for N episodes,
# each recorded as a bag. Options (see `mix3d demo --help`): --episodes N, --policy-node, --ckpt DIR.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/bootstrap.sh
# shellcheck disable=SC1091
source scripts/env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST MUJOCO_GL=egl
exec mix3d demo "$@"
