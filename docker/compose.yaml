# The split mix3d graph, one node per container, on the host network with loopback-only DDS.
# Usage (from the repo root):  CHECKPOINT=/abs/path/to/ckpt docker compose -f docker/compose.yaml up
x-mix3d: &mix3d
  image: mix3d:jazzy
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host            # Fast DDS shared-memory transport between containers
  environment:
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    MUJOCO_GL: egl
  volumes:
    - "${CHECKPOINT:-./checkpoint}:/checkpoint:ro"

services:
  sim:
    <<: *mix3d
    command: ["ros2", "run", "sim_bridge", "sim_node"]
  camera:
    <<: *mix3d
    command: ["ros2", "run", "mix3d_ros", "camera_node", "--ros-args", "-p", "checkpoint:=/checkpoint"]
  geometry:
    <<: *mix3d
    command: ["ros2", "run", "mix3d_ros", "geometry_node", "--ros-args", "-p", "checkpoint:=/checkpoint"]
  encoder:
    <<: *mix3d
    command: ["ros2", "run", "mix3d_ros", "encoder_node", "--ros-args", "-p", "checkpoint:=/checkpoint"]
  action:
    <<: *mix3d
    command: ["ros2", "run", "mix3d_ros", "action_node", "--ros-args", "-p", "checkpoint:=/checkpoint"]
