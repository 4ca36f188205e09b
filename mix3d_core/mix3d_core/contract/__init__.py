"""The robot-boundary contract: one module for what crosses between the robot and the policy.

- `topics`: topic names, message type names, camera / joint / action names, control period
- `qos`: the QoS profile of every topic, as plain Python (``mix3d_ros.qos_bridge.to_rclpy``
  turns one into an rclpy profile)
- `typestore`: the one rosbags typestore (ROS 2 Jazzy + mix3d_msgs)
- `codec`: build and parse our messages as rosbags objects
- `embodiment`: the typed description of a robot (`Embodiment`) and the compatibility check
- `robots`: the registered embodiments; the sim's WidowX is `WIDOWX` (``widowx_250s_sim``), and
  `topics`' joint, action and camera names derive from it

The names of `topics`, `codec` and `typestore` are re-exported here, so callers write
``from mix3d_core import contract`` and ``contract.ACTION_TOPIC``, ``contract.image_msg(...)``;
QoS stays namespaced (``contract.qos.ACTION``). No ROS import: mix3d_core, mix3d_ros and
sim_bridge all read the contract from here (tests/core/test_contract.py checks that nobody else
spells a topic, builds a QoS profile or makes a typestore).
"""
from __future__ import annotations

from mix3d_core.contract import codec, embodiment, qos, robots, topics, typestore
from mix3d_core.contract.codec import *  # noqa: F401,F403 - the public builders and parsers
from mix3d_core.contract.embodiment import *  # noqa: F401,F403 - Embodiment, check_compatible, ...
from mix3d_core.contract.robots import *  # noqa: F401,F403 - WIDOWX, get_embodiment, load_embodiment, ...
from mix3d_core.contract.topics import *  # noqa: F401,F403 - the public names
from mix3d_core.contract.typestore import (BUNDLED_MSGS, deserialize, mix3d_typestore, msg_type,  # noqa: F401
                                           serialize)
