"""A flood of action chunks, as a program of its own (so its work shares no interpreter with the
node under test or with the probe that times it): `python chunk_flood.py POINTS HZ`.

Every 1/HZ s it publishes a chunk of POINTS points answering the newest /joint_states stamp
(serialised once per observation), until stdin closes; then it prints how many it sent.
(Not a test module: run by test_sim_flood.py.)"""
from __future__ import annotations

import sys
import threading

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor

from mix3d_core import contract
from mix3d_ros import transport as tr
from mix3d_ros.qos_bridge import topic_qos

DT = 0.2


def main(points: int, hz: float) -> int:
    rclpy.init()
    node = rclpy.create_node("chunk_flood")
    pub = tr.RawPublisher(node, tr.TRAJECTORY, contract.ACTION_TOPIC, topic_qos(contract.ACTION_TOPIC))
    newest: dict = {}
    tr.raw_subscription(node, tr.JOINT_STATE, contract.JOINT_STATES_TOPIC,
                        lambda msg: newest.__setitem__("stamp", msg.header.stamp),
                        topic_qos(contract.JOINT_STATES_TOPIC))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    actions = np.tile([0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 1.0], (points, 1))
    sent, stamp, raw = 0, None, None
    print("ready", flush=True)
    while not stop.is_set():
        if newest.get("stamp") is not None and newest["stamp"] != stamp:
            stamp = newest["stamp"]
            raw = tr.serialize(contract.action_chunk_msg(actions, contract.stamp_ns(stamp), DT), tr.TRAJECTORY)
        if raw is not None:
            pub.publish_raw(raw)
            sent += 1
        stop.wait(1.0 / hz)
    print(sent, flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), float(sys.argv[2])))
