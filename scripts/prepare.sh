# Sourced (not run) by the README's scripts, run_demo.sh and run_tests.sh: from the repository root,
# set up (idempotent: scripts/bootstrap.sh), then put the venv and the ROS overlay in the environment.
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/bootstrap.sh
# shellcheck disable=SC1091
source scripts/env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST MUJOCO_GL=egl
