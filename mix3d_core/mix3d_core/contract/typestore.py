"""The one rosbags typestore of the project: ROS 2 Jazzy types + every mix3d_msgs message.

Bags are read and written with it, and the nodes serialise their CDR with it, so rosbags and rclpy
agree on the wire layout. The mix3d_msgs types are registered from ``.msg`` text at run time:
an installed mix3d_msgs (``share/mix3d_msgs/msg`` on ``AMENT_PREFIX_PATH``) wins, else the copies
below are used, so reading or writing a bag never needs a ROS install (a test keeps the copies
equal to ``ros2_ws/src/mix3d_msgs/msg``).
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mix3d_core.contract.topics import BUNDLE, EPISODE_EVENT, OBSERVATION, TENSOR

# Copies of ros2_ws/src/mix3d_msgs/msg/*.msg.
BUNDLED_MSGS: dict[str, str] = {
    TENSOR: """\
# One dense tensor, row-major (C order), little-endian raw bytes.
std_msgs/Header header   # stamp = capture time of the source observation
string name              # e.g. "geometry", "cond.0", "cond_mask.0"
string dtype             # numpy dtype name: float32, float16, bfloat16, uint8, bool, int64, ...
uint32[] shape
uint8[] data
""",
    BUNDLE: """\
# Several tensors computed from the same observation (e.g. conditioning tokens + masks).
std_msgs/Header header   # stamp = capture time of the source observation
Tensor[] tensors
""",
    OBSERVATION: """\
# Synchronised multi-view observation, as prepared by camera_node for the policy.
std_msgs/Header header             # stamp = capture time (stamp of the reference view)
string[] view_names                # order = policy camera order
sensor_msgs/Image[] images         # rgb8, already resized for the policy
sensor_msgs/JointState joint_state # latest joint state at capture time (may be empty)
""",
    EPISODE_EVENT: """\
# Episode lifecycle event published by the robot side / task runner.
uint8 START=0
uint8 END=1
uint8 STEP=2

std_msgs/Header header
string episode_id
string task
string instruction
int64 seed
uint8 event
bool success
uint32 steps
""",
}


def installed_msg_text(typename: str) -> str | None:
    """The ``.msg`` text of an installed ROS message type, or None."""
    pkg, _, name = typename.split("/")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        path = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    return None


@functools.lru_cache(maxsize=1)
def mix3d_typestore() -> Typestore:
    """Jazzy typestore with all mix3d_msgs messages (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for typename, bundled in BUNDLED_MSGS.items():
        store.register(get_types_from_msg(installed_msg_text(typename) or bundled, typename))
    return store


def msg_type(typename: str):
    """The rosbags message class of a ROS type name, e.g. ``msg_type(TENSOR)(...)``."""
    return mix3d_typestore().types[typename]


def serialize(msg, typename: str) -> bytes:
    return bytes(mix3d_typestore().serialize_cdr(msg, typename))


def deserialize(raw: bytes | memoryview, typename: str):
    # a memoryview, because rosbags slices the buffer and slicing `bytes` would copy it
    return mix3d_typestore().deserialize_cdr(memoryview(raw), typename)
