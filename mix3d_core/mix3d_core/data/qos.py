"""QoS profiles recorded with each topic (rosbags ``Qos``), per DESIGN.md section 3.

``ros2 bag play`` replays a topic with the QoS offered when it was recorded, so the bag must say
sensor-data for cameras and joint states, reliable depth 1 for action chunks, and transient local
for the instruction (a late subscriber must still get it); executed actions are reliable depth 10
(the recorder must not lose one: each is a training step).
"""
from __future__ import annotations

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

# RMW_DURATION_INFINITE as Jazzy's rosbag2 writes it (INT64_MAX ns); {2147483647, 4294967295} was Foxy's
_INF = QosTime(sec=9223372036, nsec=854775807)


def make_qos(reliable: bool, depth: int, transient_local: bool = False) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST, depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=_INF, lifespan=_INF, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INF, avoid_ros_namespace_conventions=False,
    )


SENSOR_DATA = make_qos(reliable=False, depth=5)
ACTION = make_qos(reliable=True, depth=1)
LATCHED = make_qos(reliable=True, depth=1, transient_local=True)
EVENTS = make_qos(reliable=True, depth=10, transient_local=True)
CLOCK = make_qos(reliable=False, depth=1)
DEFAULT = make_qos(reliable=True, depth=10)
EXECUTED = DEFAULT


def default_qos(topic: str) -> Qos:
    """The boundary QoS a topic is published with (used when the writer is not told otherwise)."""
    if topic.startswith("/camera/") or topic == "/joint_states":
        return SENSOR_DATA
    if topic == "/mix3d/action_chunk":
        return ACTION
    if topic == "/mix3d/executed_action":
        return EXECUTED
    if topic == "/mix3d/instruction":
        return LATCHED
    if topic == "/mix3d/episode":
        return EVENTS
    if topic == "/clock":
        return CLOCK
    return DEFAULT
