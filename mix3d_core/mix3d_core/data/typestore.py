"""The rosbags typestore mix3d reads and writes bags with: ROS 2 Jazzy types + mix3d_msgs.

mix3d_msgs types are registered from their ``.msg`` text at run time so that reading or writing a
bag never needs a ROS install.  An installed mix3d_msgs (``share/mix3d_msgs/msg`` on
``AMENT_PREFIX_PATH``) wins; otherwise the copy below is used (a test keeps it equal to
``ros2_ws/src/mix3d_msgs/msg/EpisodeEvent.msg``).
"""
from __future__ import annotations

import functools
import logging
import os
from pathlib import Path

from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

logger = logging.getLogger(__name__)

EPISODE_EVENT = "mix3d_msgs/msg/EpisodeEvent"

# Copy of ros2_ws/src/mix3d_msgs/msg/EpisodeEvent.msg (what bags carry).
EPISODE_EVENT_MSG = """\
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
"""

BUNDLED_MSGS: dict[str, str] = {EPISODE_EVENT: EPISODE_EVENT_MSG}


def _installed_msg_text(typename: str) -> str | None:
    pkg, _, name = typename.split("/")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        path = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    return None


@functools.lru_cache(maxsize=1)
def mix3d_typestore() -> Typestore:
    """Jazzy typestore with the mix3d_msgs types bags use (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for typename, bundled in BUNDLED_MSGS.items():
        text = _installed_msg_text(typename) or bundled
        types.update(get_types_from_msg(text, typename))
    store.register(types)
    return store
