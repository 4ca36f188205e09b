"""Replay a mix3d episode bag onto the ROS graph with its original timing (``mix3d replay BAG``).

The stored CDR bytes are published raw (no conversion), each message at
``start + (log_time - bag_start - start_offset) / rate`` of wall time.  Every topic is published
with a profile merged from the QoS profiles stored with it in the bag (the offered profiles the
recorder saw), so e.g. the instruction stays transient local.  When the bag has no ``/clock`` of
its own (or it is not selected), ``/clock`` is published at ``clock_hz`` with the bag time, like
``ros2 bag play --clock``.  Killed bags (no summary) replay up to their last complete chunk.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSReliabilityPolicy
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos

from mix3d_core import contract
from mix3d_core.data.bag_reader import BagError, BagReader
from mix3d_core.data.mcap_scan import ScanResult, has_summary, scan_chunks
from mix3d_ros.graph.replay_args import add_replay_arguments
from mix3d_ros.qos_bridge import describe, merged, to_rclpy
from mix3d_ros.transport import rclpy_type

logger = logging.getLogger(__name__)


class ReplayError(RuntimeError):
    """Bad replay request (unknown topic, bad remap, unpublishable type); the message says which."""


@dataclass(frozen=True)
class ReplayConfig:
    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    topics: tuple[str, ...] = ()                  # empty: every topic of the bag
    remap: tuple[tuple[str, str], ...] = ()       # (bag topic, published topic)
    clock_hz: float = 50.0                        # synthesized /clock; 0 = off
    wait_for_subscribers_s: float = 0.0           # wait until every topic has a subscriber
    delay_s: float = 0.0                          # pause after creating the publishers

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")
        for name in ("start_offset_s", "clock_hz", "wait_for_subscribers_s", "delay_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for old, new in self.remap:
            if not old.startswith("/") or not new.startswith("/"):
                raise ValueError(f"remap {old}:={new}: both topics must be absolute names")


def parse_remaps(items: list[str]) -> tuple[tuple[str, str], ...]:
    out = []
    for item in items:
        old, sep, new = item.partition(":=")
        if not sep or not old or not new:
            raise ReplayError(f"--remap {item!r}: expected OLD:=NEW")
        out.append((old, new))
    return tuple(out)


def bag_qos(reader: BagReader) -> dict[str, list[Qos]]:
    """topic -> offered QoS profiles stored in the MCAP channel metadata (rosbag2 layout)."""
    from mcap.reader import make_reader

    out: dict[str, list[Qos]] = {}
    for file in reader.files:
        if has_summary(file):
            with file.open("rb") as f:
                channels = make_reader(f).get_summary().channels.values()
        else:
            scan = ScanResult()
            for _ in scan_chunks(file, scan):
                pass
            channels = scan.channels.values()
        for ch in channels:
            text = ch.metadata.get("offered_qos_profiles", "")
            out[ch.topic] = parse_qos(text) if text else []
    return out


class Player:
    """Publishes one bag; ``run()`` returns per-topic publish counts."""

    def __init__(self, node, bag: str | Path, cfg: ReplayConfig) -> None:
        self.node, self.cfg = node, cfg
        self.reader = BagReader(bag)
        available = self.reader.topics
        wanted = list(cfg.topics) or sorted(available)
        unknown = [t for t in wanted if t not in available]
        if unknown:
            raise ReplayError(f"{self.reader.path}: topics {unknown} are not in the bag "
                              f"(it has {sorted(available)})")
        remap = dict(cfg.remap)
        stray = [old for old in remap if old not in wanted]
        if stray:
            raise ReplayError(f"--remap names topics that are not replayed: {stray}")
        self.wanted = set(wanted)
        qos = bag_qos(self.reader)
        self.pubs = {}
        for topic in wanted:
            msgtype = available[topic][0]
            try:
                cls = rclpy_type(msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                raise ReplayError(f"{topic}: cannot publish {msgtype} here ({exc}); "
                                  f"leave it out with --topics") from exc
            profile = merged(qos.get(topic, []), topic)
            out_topic = remap.get(topic, topic)
            self.pubs[topic] = node.create_publisher(cls, out_topic, to_rclpy(profile))
            logger.info("%s -> %s [%s] %s", topic, out_topic, msgtype, describe(profile))
        self.clock_pub = None
        if cfg.clock_hz > 0 and contract.CLOCK_TOPIC not in self.wanted:
            self.clock_pub = node.create_publisher(rclpy_type(contract.CLOCK), contract.CLOCK_TOPIC,
                                                   to_rclpy(contract.qos.CLOCK))
        first = next(self.reader.messages(), None)
        if first is None:
            raise ReplayError(f"{self.reader.path}: the bag has no messages")
        self.bag_start = first.log_time
        self.counts: dict[str, int] = {t: 0 for t in wanted}

    def _wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + self.cfg.wait_for_subscribers_s
        while rclpy.ok() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return
            time.sleep(0.02)
        missing = [t for t, p in self.pubs.items() if p.get_subscription_count() == 0]
        if missing:
            logger.warning("no subscriber after %.1f s on %s; replaying anyway",
                           self.cfg.wait_for_subscribers_s, missing)

    def _clock_bytes(self, t_ns: int) -> bytes:
        return contract.serialize(contract.clock_msg(t_ns), contract.CLOCK)

    def _sleep_until(self, wall: float, t_play: int, wall_start: float, state: dict) -> bool:
        """Sleep until ``wall`` (monotonic), ticking /clock; False when ROS shut down meanwhile."""
        period = 1.0 / self.cfg.clock_hz if self.clock_pub is not None else None
        while rclpy.ok():
            now = time.monotonic()
            if period is not None and now >= state["next_clock"]:
                bag_now = t_play + int((now - wall_start) * self.cfg.rate * 1e9)
                self.clock_pub.publish(self._clock_bytes(bag_now))
                state["next_clock"] = now + period
            if now >= wall:
                return True
            until = wall if period is None else min(wall, state["next_clock"])
            time.sleep(min(max(until - now, 0.0), 0.05))
        return False

    def _one_pass(self) -> bool:
        t_play = self.bag_start + int(self.cfg.start_offset_s * 1e9)
        wall_start = time.monotonic()
        state = {"next_clock": wall_start}
        for msg in self.reader.messages(self.wanted):
            if msg.log_time < t_play:
                continue
            wall = wall_start + (msg.log_time - t_play) / 1e9 / self.cfg.rate
            if not self._sleep_until(wall, t_play, wall_start, state):
                return False
            self.pubs[msg.topic].publish(msg.data)
            self.counts[msg.topic] += 1
        return True

    def run(self) -> dict:
        if self.cfg.wait_for_subscribers_s > 0:
            self._wait_for_subscribers()
        if self.cfg.delay_s > 0:
            time.sleep(self.cfg.delay_s)
        t0, passes = time.monotonic(), 0
        while rclpy.ok():
            finished = self._one_pass()
            passes += finished
            if not (finished and self.cfg.loop):
                break
        # reliable samples still in flight would be lost if the process exited right away
        for pub in self.pubs.values():
            if pub.qos_profile.reliability == QoSReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=2))
        return {"bag": str(self.reader.path), "published": self.counts, "passes": passes,
                "duration_s": round(time.monotonic() - t0, 3)}

    def close(self) -> None:
        self.reader.close()


def render_video(bag: str, out: str) -> int:
    from mix3d_core.data.episode_video import render_episode_video

    try:
        path, n = render_episode_video(bag, out)
    except (BagError, OSError, ValueError) as exc:
        print(f"mix3d replay: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({n} frames)", flush=True)
    return 0


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    if getattr(args, "video", None):
        return render_video(args.bag, args.video)
    try:
        cfg = ReplayConfig(rate=args.rate, loop=args.loop, start_offset_s=args.start_offset,
                           topics=tuple(args.topics), remap=parse_remaps(args.remap),
                           clock_hz=args.clock_hz, wait_for_subscribers_s=args.wait_for_subscribers,
                           delay_s=args.delay)
    except (ValueError, ReplayError) as exc:
        print(f"mix3d replay: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=ros_args)
    node = rclpy.create_node("mix3d_replay")
    player = None
    try:
        player = Player(node, args.bag, cfg)
        result = player.run()
    except (BagError, ReplayError) as exc:
        print(f"mix3d replay: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(result), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="replay", description=__doc__.splitlines()[0])
    add_replay_arguments(parser)
    args, ros_args = parser.parse_known_args(argv)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run(args, ros_args)


if __name__ == "__main__":
    sys.exit(main())
