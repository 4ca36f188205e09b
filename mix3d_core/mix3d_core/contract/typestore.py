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

from mix3d_core.contract.topics import BUNDLE, EPISODE_EVENT, OBSERVATION, SHM_REF, TENSOR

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
    SHM_REF: """\
# Where a message published through shared memory lies (same-host links of the policy graph).
# The payload is the CDR of a `message_type` message in slot `slot` of segment `segment`; a reader
# uses it only while the slot's generation still equals `generation` (else it was overwritten).
std_msgs/Header header   # the payload message's stamp
string message_type      # e.g. mix3d_msgs/msg/TensorBundle
string host              # kernel boot id of the publisher: a reader on another host uses DDS
string segment           # POSIX shared-memory name (/dev/shm/<segment>)
uint32 publisher_pid
uint32 slot
uint64 offset            # payload start in the segment (bytes)
uint64 size              # payload bytes
uint64 sequence          # the publisher's message count on this link
uint64 generation        # the slot's generation when the payload was complete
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
