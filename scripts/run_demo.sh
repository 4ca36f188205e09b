#!/usr/bin/env bash
# The README's main command. Sets up (idempotent), then runs the main job: the shipped policy
# (checkpoints/mix3d_tiny_gated) drives the sim robot through the live ROS graph for N episodes,
# each recorded as a bag. Options (see `mix3d demo --help`): --episodes N, --policy-node, --ckpt DIR.
set -euo pipefail
# shellcheck source=scripts/prepare.sh
source "$(dirname "${BASH_SOURCE[0]}")/prepare.sh"
exec mix3d demo "$@"
