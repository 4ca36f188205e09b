"""Test publisher process for the recorder tests: publishes boundary topics + episode events.

Publishes with reliable QoS (so the message counts are exact) except the instruction and episode
events (reliable + transient local, as on the robot).  Before the first episode it publishes the
instruction and camera_info once (the recorder must carry them into the bag).  Waits for the
recorder to subscribe to every topic, then runs ``--episodes`` episodes of ``--steps`` steps at
``--hz``; each step publishes both camera images, joint states, an action chunk and /clock.
Prints one JSON line per published message group ("step" lines, flushed, so a test can act
mid-episode) and a final JSON line {"published": {episode_id: {topic: [sha256, ...]}}}.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from mix3d_core import contract
from mix3d_core.contract import EPISODE_EVENT, mix3d_typestore
from mix3d_ros.transport import rclpy_type

CAMERAS = ("primary", "wrist")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--hz", type=float, default=20.0)
    ap.add_argument("--no-end", action="store_true", help="never send END for the last episode")
    ap.add_argument("--wait", type=float, default=20.0, help="seconds to wait for subscribers")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t_start = time.time()
    ts = mix3d_typestore()
    rng = np.random.default_rng(args.seed)
    rclpy.init()
    node = rclpy.create_node("episode_publisher")
    data_qos = QoSProfile(depth=200, reliability=QoSReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    topics = {contract.image_topic(c): (contract.IMAGE, data_qos) for c in CAMERAS}
    topics |= {contract.camera_info_topic(c): (contract.CAMERA_INFO, data_qos) for c in CAMERAS}
    topics |= {contract.JOINT_STATES_TOPIC: (contract.JOINT_STATE, data_qos), contract.ACTION_TOPIC: (contract.TRAJECTORY, data_qos),
               contract.CLOCK_TOPIC: (contract.CLOCK, data_qos), contract.INSTRUCTION_TOPIC: (contract.STRING, latched),
               contract.EPISODE_TOPIC: (EPISODE_EVENT, latched)}
    pubs = {t: node.create_publisher(rclpy_type(mt), t, q) for t, (mt, q) in topics.items()}
    deadline = time.monotonic() + args.wait
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.02)
    missing = [t for t, p in pubs.items() if not p.get_subscription_count()]
    if missing:
        print(json.dumps({"error": f"no subscriber on {missing}"}), flush=True)
        return 3
    print(json.dumps({"ready": time.time(), "t_start": t_start}), flush=True)
    time.sleep(0.2)  # let the subscriber side finish matching too

    published: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] = {}

    def pub(topic: str, msg) -> None:
        raw = bytes(ts.serialize_cdr(msg, topics[topic][0]))
        pubs[topic].publish(raw)
        payload = bytes(msg.data) if topic.endswith("image_raw") else raw
        current.setdefault(topic, []).append(hashlib.sha256(payload).hexdigest())

    t_sim = 1_000_000_000
    outside: dict[str, list[str]] = {}
    current = outside
    pub(contract.INSTRUCTION_TOPIC, contract.string_msg("pick up the red block"))
    for c in CAMERAS:
        pub(contract.camera_info_topic(c), contract.camera_info_msg(np.eye(3) * 50, 40, 32, t_sim, f"{c}_optical_frame"))
    time.sleep(0.3)
    period = 1.0 / args.hz
    for ep in range(args.episodes):
        eid = f"ep_{args.seed}_{ep}"
        current = published.setdefault(eid, {})
        pub(contract.EPISODE_TOPIC, contract.episode_event_msg(contract.EVENT_START, t_sim, episode_id=eid, task="pick_red",
                                                 instruction="pick up the red block", seed=100 + ep))
        time.sleep(period)
        for step in range(args.steps):
            t_sim += 200_000_000
            for c in CAMERAS:
                pub(contract.image_topic(c), contract.image_msg(rng.integers(0, 256, (32, 40, 3), dtype=np.uint8), t_sim))
            pub(contract.JOINT_STATES_TOPIC, contract.joint_state_msg([f"j{i}" for i in range(8)], rng.standard_normal(8),
                                                        rng.standard_normal(8), t_sim))
            pub(contract.ACTION_TOPIC, contract.action_chunk_msg(rng.standard_normal((4, 7)), t_sim))
            pub(contract.CLOCK_TOPIC, contract.clock_msg(t_sim))
            print(json.dumps({"episode": eid, "step": step, "t": time.time()}), flush=True)
            time.sleep(period)
        if args.no_end and ep == args.episodes - 1:
            break
        pub(contract.EPISODE_TOPIC, contract.episode_event_msg(contract.EVENT_END, t_sim, episode_id=eid, task="pick_red",
                                                 instruction="pick up the red block", seed=100 + ep,
                                                 success=ep % 2 == 0, steps=args.steps))
        time.sleep(period)
    acked = all(p.wait_for_all_acked(rclpy.duration.Duration(seconds=3)) for p in pubs.values())
    print(json.dumps({"published": published, "outside": outside, "acked": acked, "t": time.time()}),
          flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
