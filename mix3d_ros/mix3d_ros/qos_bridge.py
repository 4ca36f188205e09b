"""QoS on the ROS side: the one place a contract `QosSpec` becomes an rclpy ``QoSProfile``.

Every node, the sim node, the recorder and the replay get their rclpy profiles from `to_rclpy`
(the profiles themselves are in ``mix3d_core.contract.qos``). Besides, QoS between the graph and
bags: the recorder stores the profiles the publishers offered (what ``ros2 bag play`` and our
replay use later) and subscribes with a profile compatible with all of them; the replay publishes
with a profile merged from the stored ones. DDS discovery does not carry history/depth (rclpy
reports history UNKNOWN, depth 0), so those are filled from the contract profile of the topic.
"""
from __future__ import annotations

from collections.abc import Sequence

from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from mix3d_core.contract import qos as cq


def to_rclpy(spec: cq.QosSpec | Qos, depth: int | None = None) -> QoSProfile:
    """A contract profile (or a rosbags ``Qos`` read from a bag) -> rclpy ``QoSProfile``;
    ``depth`` overrides the profile's depth. Unset timing policies stay at the middleware default."""
    if isinstance(spec, Qos):
        spec = cq.from_bag(spec)
    if depth is not None:
        spec = spec.with_depth(max(1, int(depth)))
    timing = {name: Duration(seconds=value) for name, value in
              (("deadline", spec.deadline), ("lifespan", spec.lifespan),
               ("liveliness_lease_duration", spec.liveliness_lease)) if value is not None}
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST if spec.history == cq.KEEP_LAST else QoSHistoryPolicy.KEEP_ALL,
        depth=spec.depth,
        reliability=QoSReliabilityPolicy.RELIABLE if spec.reliable else QoSReliabilityPolicy.BEST_EFFORT,
        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if spec.latched else QoSDurabilityPolicy.VOLATILE,
        **timing,
    )


def topic_qos(topic: str, depth: int | None = None) -> QoSProfile:
    """The rclpy profile the contract gives ``topic`` (``depth`` overrides its depth)."""
    return to_rclpy(cq.for_topic(topic), depth)


def stored_qos(profile: QoSProfile, topic: str) -> Qos:
    """An offered (discovered) rclpy profile as the rosbags ``Qos`` written to the bag."""
    fallback = cq.for_topic(topic)
    known_history = profile.history in (QoSHistoryPolicy.KEEP_LAST, QoSHistoryPolicy.KEEP_ALL)
    depth = int(profile.depth) if known_history and profile.depth > 0 else fallback.depth
    return cq.to_bag(cq.QosSpec(
        reliability=cq.RELIABLE if profile.reliability == QoSReliabilityPolicy.RELIABLE else cq.BEST_EFFORT,
        durability=cq.TRANSIENT_LOCAL if profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL else cq.VOLATILE,
        depth=depth))


def merged(offered: Sequence[Qos], topic: str) -> Qos:
    """One profile compatible with every offered one: reliable / transient local only if all are.

    A reliable subscriber never matches a best-effort publisher and a transient-local subscriber
    never matches a volatile one, so one weaker publisher downgrades the whole topic (this is
    what rosbag2's recorder does too).
    """
    if not offered:
        return cq.to_bag(cq.for_topic(topic))
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    depths = [q.depth for q in offered if q.history != QosHistory.UNKNOWN and q.depth > 0]
    depth = max(depths) if depths else cq.for_topic(topic).depth
    return cq.to_bag(cq.QosSpec(reliability=cq.RELIABLE if reliable else cq.BEST_EFFORT,
                                durability=cq.TRANSIENT_LOCAL if latched else cq.VOLATILE, depth=depth))


def describe(qos: Qos) -> str:
    return cq.from_bag(qos).describe()
