"""mix3d_ros: thin ROS 2 nodes over mix3d_core.

Rooms (docs/architecture.md, "Rooms and imports"); an arrow points the one way imports may go:

- the package top: libraries every room shares (``transport``: raw CDR publish/subscribe over the
  contract codec; ``qos_bridge``: the only rclpy QoSProfile builder; ``input_guard``);
- ``nodes``: the rclpy nodes and their node-side helpers (stages, gating, parameters, diagnostics);
- ``graph``: processes of a whole graph: launcher and profiles, graph evaluation, live collection,
  replay, the transport self-test, test and benchmark tools;
- ``cli``: the ``mix3d`` verbs that need ROS (argument parsing; they start graph or nodes code).

cli -> graph -> nodes -> top; tests/test_architecture.py enforces it.
"""
