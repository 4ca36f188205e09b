"""recorder_node: records the robot-boundary topics into one rosbag2 (MCAP) bag per episode.

Topics: ``/camera/<name>/image_raw`` and ``/camera/<name>/camera_info`` for every name in
``cameras``, ``/joint_states``, ``/mix3d/action_chunk``, ``/mix3d/executed_action`` (what the
robot executed each tick: the training action), ``/mix3d/instruction``, ``/clock``,
``/mix3d/episode`` (EpisodeEvent START/END split the bags) and any ``extra_topics``.

A topic is subscribed once its first publisher is discovered, with a QoS compatible with every
publisher (reliable / transient local only when all of them are); the discovery is re-checked
every ``discovery_period`` and a topic is re-subscribed when a new publisher needs a weaker
profile.  The offered profiles go into the bag, so ``ros2 bag play`` replays with them.

Subscriptions are raw: the CDR bytes from the middleware go straight into the bag (no Python
message conversion); they are written in receive order after ``reorder_window`` (see
``ReorderBuffer``).  The writer closes an MCAP chunk every ``chunk_size`` bytes and at least
every ``flush_interval`` seconds, so a killed recorder loses at most the last chunk (plus the
messages still in the reorder window); SIGINT or SIGTERM close the open bag properly.  Episode splitting rules: ``mix3d_ros.nodes.episode_recorder``.
Bag time = the middleware's receive time (wall clock), or ROS time when ``use_sim_time`` is set;
header stamps stay the robot's (sim) time.  Each bag says which in its custom_data
(``mix3d.log_time_clock``, ``mix3d.header_stamp_clock``), and which robot it recorded
(``mix3d.embodiment``, from the ``embodiment`` parameter, seen through ``cameras``).
"""
from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass

import rclpy
from rclpy.node import Node
from rosbags.interfaces import QosDurability, QosReliability

from mix3d_core import contract
from mix3d_core.contract import WIDOWX, boundary_topics, load_embodiment
from mix3d_core.data.bag_writer import BagWriterConfig
from mix3d_ros.nodes.episode_recorder import EpisodeRecorder, ReorderBuffer
from mix3d_ros.nodes.params import Param, ParamError, declare_params
from mix3d_ros.qos_bridge import describe, merged, stored_qos, to_rclpy
from mix3d_ros.spin import spin_until_shutdown
from mix3d_ros.transport import rclpy_type

logger = logging.getLogger(__name__)

PARAMS = (
    Param("out_dir", str, "bags", "folder the episode bags are written to (created with the first bag)",
          required=True),
    Param("cameras", "str[]", list(contract.DEFAULT_CAMERAS), "camera names: /camera/<name>/{image_raw,camera_info}"),
    Param("embodiment", str, WIDOWX.name, "the recorded robot, stored in every bag's metadata: a registered "
          "embodiment name or a JSON/YAML file of one (mix3d_core.contract.embodiment)"),
    # [""] rather than []: rclpy types an empty list default as a byte array
    Param("extra_topics", "str[]", [""], "more topics to record (their type comes from discovery)"),
    Param("split_episodes", bool, True, "one bag per EpisodeEvent START..END (else one bag per run)"),
    Param("chunk_size", int, 1 << 20, "bytes of messages per MCAP chunk", min=1024),
    Param("flush_interval", float, 1.0, "close the chunk in progress at least this often (s)", min=0.01),
    Param("queue_depth", int, 100, "subscription queue depth per topic", min=1),
    Param("discovery_period", float, 0.2, "how often publishers are re-checked (s)", min=0.01),
    Param("preroll", float, 0.5, "latest sensor messages up to this long (s) before START join the "
          "episode (the reset observation)", min=0.0),
    Param("reorder_window", float, 0.3, "messages wait this long (s) to be written in receive order",
          min=0.0),
)


@dataclass
class _Subscribed:
    sub: object
    msgtype: str
    key: tuple[QosReliability, QosDurability]
    gids: frozenset[bytes]


class RecorderNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder_node", **kwargs)
        self.p = declare_params(self, PARAMS)
        cameras = self.p["cameras"]
        if len(set(cameras)) != len(cameras) or any(not c or "/" in c for c in cameras):
            raise ParamError(f"parameter 'cameras' must be unique names without '/', got {cameras}")
        self.topics: dict[str, str | None] = dict(boundary_topics(cameras))
        for topic in filter(None, self.p["extra_topics"]):
            if not topic.startswith("/"):
                raise ParamError(f"parameter 'extra_topics': {topic!r} is not an absolute topic name")
            self.topics.setdefault(topic, None)
        try:
            embodiment = load_embodiment(self.p["embodiment"])
        except ValueError as exc:
            raise ParamError(f"parameter 'embodiment': {exc}") from None
        if tuple(cameras) != embodiment.camera_names:
            embodiment = embodiment.with_cameras(cameras)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        cfg = BagWriterConfig(chunk_size=self.p["chunk_size"], flush_interval_s=self.p["flush_interval"],
                              log_time_clock="sim_time" if self._sim_time else "wall_clock")
        self.recorder = EpisodeRecorder(self.p["out_dir"], cfg, split=self.p["split_episodes"],
                                      preroll_s=self.p["preroll"], embodiment=embodiment)
        self.subs: dict[str, _Subscribed] = {}
        self._type_warned: set[tuple[str, str]] = set()
        self.pending = ReorderBuffer()
        self._window_ns = int(self.p["reorder_window"] * 1e9)
        self._discover()
        self.create_timer(self.p["discovery_period"], self._discover)
        self.create_timer(self.p["flush_interval"], self.recorder.flush)
        self.create_timer(0.05, self._release)
        logger.info("recording %d topics into %s", len(self.topics), self.recorder.out_dir)

    # -- discovery and QoS adaptation ------------------------------------------------------
    def _discover(self) -> None:
        if not self.context.ok():
            return
        for topic, expected in self.topics.items():
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            current = self.subs.get(topic)
            msgtype = expected or (current.msgtype if current else infos[0].topic_type)
            for info in infos:
                if info.topic_type != msgtype and (topic, info.topic_type) not in self._type_warned:
                    self._type_warned.add((topic, info.topic_type))
                    logger.error("%s: publisher %s offers %s, expected %s: not recorded", topic,
                                 info.node_name, info.topic_type, msgtype)
            infos = [i for i in infos if i.topic_type == msgtype]
            gids = frozenset(bytes(i.endpoint_gid) for i in infos)
            if not infos or (current is not None and current.gids == gids):
                continue
            offered = [stored_qos(i.qos_profile, topic) for i in infos]
            want = merged(offered, topic)
            key = (want.reliability, want.durability)
            self.recorder.set_qos(topic, offered)
            if current is not None and current.key == key:
                current.gids = gids
                continue
            if current is not None:
                logger.info("%s: publishers changed, re-subscribing as %s", topic, describe(want))
                self.destroy_subscription(current.sub)
            try:
                cls = rclpy_type(msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                if (topic, msgtype) not in self._type_warned:
                    self._type_warned.add((topic, msgtype))
                    logger.error("%s: no Python type support for %s (%s): not recorded", topic, msgtype, exc)
                continue
            qos = to_rclpy(want, depth=max(self.p["queue_depth"], want.depth))
            sub = self.create_subscription(cls, topic, self._callback(topic, msgtype), qos, raw=True)
            self.subs[topic] = _Subscribed(sub, msgtype, key, gids)
            logger.info("%s [%s]: subscribed %s (%d publishers)", topic, msgtype, describe(want), len(infos))

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds if self._sim_time else time.time_ns()

    def _callback(self, topic: str, msgtype: str):
        push = self.pending.push

        def on_raw(data: bytes, info) -> None:
            # the middleware's receive stamp (wall clock) is free of executor delays
            t_ns = info.get("received_timestamp", 0) if not self._sim_time else 0
            push(t_ns if t_ns > 0 else self._now_ns(), topic, msgtype, data)

        return on_raw

    def _release(self, everything: bool = False) -> None:
        until = None if everything else self._now_ns() - self._window_ns
        for topic, msgtype, data, t_ns in self.pending.pop_until(until):
            self.recorder.on_message(topic, msgtype, data, t_ns)

    def close(self) -> None:
        for s in self.subs.values():
            self.destroy_subscription(s.sub)
        self.subs.clear()
        self._release(everything=True)
        self.recorder.close()


def main(argv: list[str] | None = None) -> int:
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    rclpy.init(args=argv)   # installs rclpy's SIGINT and SIGTERM handlers: spin ends, bag closes
    try:
        node = RecorderNode()
    except ParamError as exc:
        print(f"recorder_node: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        spin_until_shutdown(lambda: rclpy.spin(node))
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    for bag in node.recorder.bags:
        print(bag, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
