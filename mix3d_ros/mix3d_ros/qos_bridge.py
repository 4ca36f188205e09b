"""QoS between the ROS graph and bags: rclpy ``QoSProfile`` <-> rosbags ``Qos``, and adaptation.

The recorder stores the profiles the publishers offered (what ``ros2 bag play`` and our replay
use later) and subscribes with a profile compatible with all of them; the replay publishes with a
profile merged from the stored ones.  DDS discovery does not carry history/depth (rclpy reports
history UNKNOWN, depth 0), so those are filled from the boundary defaults of the topic
(``mix3d_core.data.qos.default_qos``) when stored.
"""
from __future__ import annotations

from collections.abc import Sequence

from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from mix3d_core.data.qos import default_qos, make_qos


def stored_qos(profile: QoSProfile, topic: str) -> Qos:
    """An offered (discovered) rclpy profile as the rosbags ``Qos`` written to the bag."""
    fallback = default_qos(topic)
    known_history = profile.history in (QoSHistoryPolicy.KEEP_LAST, QoSHistoryPolicy.KEEP_ALL)
    depth = int(profile.depth) if known_history and profile.depth > 0 else fallback.depth
    return make_qos(reliable=profile.reliability == QoSReliabilityPolicy.RELIABLE, depth=depth,
                    transient_local=profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL)


def merged(offered: Sequence[Qos], topic: str) -> Qos:
    """One profile compatible with every offered one: reliable / transient local only if all are.

    A reliable subscriber never matches a best-effort publisher and a transient-local subscriber
    never matches a volatile one, so one weaker publisher downgrades the whole topic (this is
    what rosbag2's recorder does too).
    """
    if not offered:
        return default_qos(topic)
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    depths = [q.depth for q in offered if q.history != QosHistory.UNKNOWN and q.depth > 0]
    depth = max(depths) if depths else default_qos(topic).depth
    return make_qos(reliable=reliable, depth=depth, transient_local=latched)


def to_rclpy(qos: Qos, depth: int | None = None) -> QoSProfile:
    """rosbags ``Qos`` -> rclpy ``QoSProfile`` (KEEP_LAST; ``depth`` overrides the stored one)."""
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST,
        depth=max(1, int(depth if depth is not None else qos.depth)),
        reliability=(QoSReliabilityPolicy.RELIABLE if qos.reliability == QosReliability.RELIABLE
                     else QoSReliabilityPolicy.BEST_EFFORT),
        durability=(QoSDurabilityPolicy.TRANSIENT_LOCAL if qos.durability == QosDurability.TRANSIENT_LOCAL
                    else QoSDurabilityPolicy.VOLATILE),
    )


def describe(qos: Qos) -> str:
    rel = "reliable" if qos.reliability == QosReliability.RELIABLE else "best_effort"
    dur = "transient_local" if qos.durability == QosDurability.TRANSIENT_LOCAL else "volatile"
    return f"{rel}/{dur}/depth={qos.depth}"
