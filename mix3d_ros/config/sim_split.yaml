# Profile "sim_split": the MuJoCo sim robot + camera_node + the split policy graph.
#   pip installs:  mix3d up sim_split [--checkpoint DIR]   (default: the shipped checkpoint)
#   ROS installs:  ros2 launch mix3d_ros sim_split.launch.py [checkpoint:=DIR]
# `processes` are started in order; `parameters` are each node's ROS parameters.
description: sim_node + camera_node + geometry_node -> encoder_node -> action_node
processes:
  - {package: sim_bridge, executable: sim_node}
  - {package: mix3d_ros, executable: camera_node}
  - {package: mix3d_ros, executable: geometry_node}
  - {package: mix3d_ros, executable: encoder_node}
  - {package: mix3d_ros, executable: action_node}
parameters:
  sim_node:
    task: carrot_on_plate
    seed: 0
    image_size: 224
    real_time_factor: 1.0
    max_steps: 60
    auto_reset: true          # no task runner here: the next episode (next seed) starts 2 s after one ends
  camera_node:
    source: topics
    camera_names: [primary, wrist]
    image_size: auto          # the checkpoint's view size (its config.json)
    sync_tolerance: 0.01
  geometry_node:
    checkpoint: ""          # empty = the shipped checkpoints/mix3d_tiny_gated
    max_age: 1.0
  encoder_node:
    checkpoint: ""          # empty = the shipped checkpoints/mix3d_tiny_gated
    max_age: 1.0
  action_node:
    checkpoint: ""          # empty = the shipped checkpoints/mix3d_tiny_gated
    max_age: 1.0
    noise_seed: -1
