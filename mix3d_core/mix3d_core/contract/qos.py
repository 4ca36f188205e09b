"""QoS of every topic we publish, as plain Python (no ROS): the robot boundary and the graph.

A `QosSpec` describes a profile; ``mix3d_ros.qos_bridge.to_rclpy`` is the one place it becomes an
rclpy ``QoSProfile``, and `to_bag` turns it into the rosbags ``Qos`` stored with a topic in a bag
(``ros2 bag play`` and our replay offer that profile again). Topic -> profile: `for_topic`.

Why each profile:
- cameras, camera_info and joint states: sensor data (best effort, depth 5): a late frame is
  worth less than the next one, and a lost one must not stall the stream.
- action chunks: reliable depth 1: the robot side only wants the newest chunk, but must get it.
- executed actions: reliable depth 10: the recorder must not lose one, each is a training step.
- instruction: reliable transient local depth 1: a subscriber that starts late still gets the
  current instruction (and only that one).
- episode events: reliable transient local depth 10: a late recorder or task runner still sees
  the START of the running episode, and a quick END/START pair is not overwritten.
- clock: reliable depth 1, volatile. A reliable publisher matches both reliable and best-effort
  subscribers (rclpy's sim-time subscription is best effort, our tools subscribe reliably), while
  a best-effort publisher would silently match no reliable subscriber. Depth 1: only the newest
  time matters, so reliability costs nothing at the control rate on one machine.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

from mix3d_core.contract import topics as _t

RELIABLE, BEST_EFFORT = "reliable", "best_effort"
VOLATILE, TRANSIENT_LOCAL = "volatile", "transient_local"
KEEP_LAST, KEEP_ALL = "keep_last", "keep_all"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile. deadline / lifespan / liveliness_lease: seconds, None = infinite (the
    middleware default). depth is the KEEP_LAST queue length (ignored by KEEP_ALL)."""

    reliability: str = RELIABLE
    durability: str = VOLATILE
    history: str = KEEP_LAST
    depth: int = 10
    deadline: float | None = None
    lifespan: float | None = None
    liveliness_lease: float | None = None

    def __post_init__(self) -> None:
        for name, value, allowed in (("reliability", self.reliability, (RELIABLE, BEST_EFFORT)),
                                     ("durability", self.durability, (VOLATILE, TRANSIENT_LOCAL)),
                                     ("history", self.history, (KEEP_LAST, KEEP_ALL))):
            if value not in allowed:
                raise ValueError(f"QosSpec.{name} must be one of {allowed}, got {value!r}")
        if not isinstance(self.depth, int) or self.depth < 1:
            raise ValueError(f"QosSpec.depth must be an int >= 1, got {self.depth!r}")
        for name in ("deadline", "lifespan", "liveliness_lease"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise ValueError(f"QosSpec.{name} must be None (infinite) or finite seconds > 0, "
                                 f"got {value!r}")

    @property
    def reliable(self) -> bool:
        return self.reliability == RELIABLE

    @property
    def latched(self) -> bool:
        return self.durability == TRANSIENT_LOCAL

    def with_depth(self, depth: int) -> QosSpec:
        return dataclasses.replace(self, depth=depth)

    def describe(self) -> str:
        return f"{self.reliability}/{self.durability}/depth={self.depth}"


def sensor(depth: int = 5) -> QosSpec:
    """Best effort, volatile: rclpy's ``qos_profile_sensor_data`` at depth 5."""
    return QosSpec(reliability=BEST_EFFORT, depth=depth)


def reliable(depth: int = 10, latched: bool = False) -> QosSpec:
    return QosSpec(reliability=RELIABLE, durability=TRANSIENT_LOCAL if latched else VOLATILE,
                   depth=depth)


SENSOR_DATA = sensor(5)
SENSOR_LATEST = sensor(1)  # a stage that should always work on the newest observation
ACTION = reliable(1)
EXECUTED = reliable(10)
INSTRUCTION = reliable(1, latched=True)
EPISODE = reliable(10, latched=True)
CLOCK = reliable(1)
SIM_STATS = reliable(10, latched=True)
DIAGNOSTICS = reliable(10)
INTERNAL = reliable(2)  # tensor topics between stages: reliable, shallow (only the newest work)
DEFAULT = reliable(10)
ESTOP = reliable(1, latched=True)  # a node that starts late still learns that the robot is stopped
CONTROLLER = reliable(1)  # a JTC acts on the newest trajectory only
EMBODIMENT = reliable(1, latched=True)  # a policy node that starts late still learns what the robot is

_BY_TOPIC = {_t.JOINT_STATES_TOPIC: SENSOR_DATA, _t.ACTION_TOPIC: ACTION,
             _t.EXECUTED_ACTION_TOPIC: EXECUTED, _t.INSTRUCTION_TOPIC: INSTRUCTION,
             _t.EPISODE_TOPIC: EPISODE, _t.CLOCK_TOPIC: CLOCK, _t.OBSERVATION_TOPIC: SENSOR_DATA,
             _t.GEOMETRY_TOPIC: INTERNAL, _t.CONDITIONING_TOPIC: INTERNAL,
             _t.DIAGNOSTICS_TOPIC: DIAGNOSTICS, _t.SIM_STATS_TOPIC: SIM_STATS,
             _t.ESTOP_TOPIC: ESTOP, _t.ARM_CONTROLLER_TOPIC: CONTROLLER,
             _t.GRIPPER_CONTROLLER_TOPIC: CONTROLLER, _t.EMBODIMENT_TOPIC: EMBODIMENT}


def for_topic(topic: str) -> QosSpec:
    """The profile a topic is published with (DEFAULT for topics the contract does not name)."""
    if topic.startswith(_t.CAMERA_PREFIX):
        return SENSOR_DATA
    if topic.endswith("/joint_trajectory"):  # any controller's name: /<controller>/joint_trajectory
        return CONTROLLER
    return _BY_TOPIC.get(topic, DEFAULT)


# ------------------------------------------------------------------------ bags (rosbags ``Qos``)
# RMW_DURATION_INFINITE as Jazzy's rosbag2 writes it (INT64_MAX ns); {2147483647, 4294967295} was Foxy's
_INF = QosTime(sec=9223372036, nsec=854775807)


def _bag_time(seconds: float | None) -> QosTime:
    if seconds is None:
        return _INF
    ns = int(round(seconds * 1e9))
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def to_bag(spec: QosSpec) -> Qos:
    """The rosbags ``Qos`` (``offered_qos_profiles`` entry of a bag) of a profile."""
    return Qos(
        history=QosHistory.KEEP_LAST if spec.history == KEEP_LAST else QosHistory.KEEP_ALL,
        depth=spec.depth,
        reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if spec.latched else QosDurability.VOLATILE,
        deadline=_bag_time(spec.deadline), lifespan=_bag_time(spec.lifespan),
        liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_bag_time(spec.liveliness_lease),
        avoid_ros_namespace_conventions=False,
    )


def from_bag(qos: Qos, depth: int | None = None) -> QosSpec:
    """A stored profile as a `QosSpec`: reliability and durability, KEEP_LAST with ``depth``
    (default: the stored depth, at least 1: discovered profiles carry history UNKNOWN, depth 0).
    Deadline, lifespan and liveliness are not carried over: a replay runs at its own pace."""
    return QosSpec(
        reliability=RELIABLE if qos.reliability == QosReliability.RELIABLE else BEST_EFFORT,
        durability=TRANSIENT_LOCAL if qos.durability == QosDurability.TRANSIENT_LOCAL else VOLATILE,
        depth=max(1, int(depth if depth is not None else qos.depth)),
    )
