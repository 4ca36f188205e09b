"""ROS plumbing check: two processes pass a mix3d_msgs/Tensor and a sensor_msgs/Image over loopback.

`plumbing_check` (no arguments) starts a listener subprocess, publishes a stamped random tensor and
a random rgb8 image from this process, and succeeds when the listener reports the same payload
hashes and stamps. It proves that rclpy, the Fast DDS RMW, the colcon-built mix3d_msgs and the
loopback-only discovery work on this machine.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time

import numpy as np

from mix3d_core.contract import PLUMBING_IMAGE_TOPIC as IMAGE_TOPIC
from mix3d_core.contract import PLUMBING_TENSOR_TOPIC as TENSOR_TOPIC
from mix3d_ros.transport import qos_reliable


def _sha(b) -> str:
    return hashlib.sha256(bytes(b)).hexdigest()


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def run_listener(timeout_s: float) -> int:
    """Receive one tensor and one image; print a JSON line describing them."""
    import rclpy
    from mix3d_msgs.msg import Tensor
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node("mix3d_plumbing_listener")
    qos = qos_reliable(depth=10)
    got: dict[str, dict] = {}

    def on_tensor(msg):
        got["tensor"] = {"sha": _sha(msg.data), "stamp_ns": _stamp_ns(msg.header), "name": msg.name,
                         "dtype": msg.dtype, "shape": list(msg.shape)}

    def on_image(msg):
        got["image"] = {"sha": _sha(msg.data), "stamp_ns": _stamp_ns(msg.header),
                        "encoding": msg.encoding, "shape": [msg.height, msg.width]}

    node.create_subscription(Tensor, TENSOR_TOPIC, on_tensor, qos)
    node.create_subscription(Image, IMAGE_TOPIC, on_image, qos)
    print(json.dumps({"ready": True}), flush=True)
    deadline = time.monotonic() + timeout_s
    while len(got) < 2 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"received": got}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if len(got) == 2 else 1


def run_talker(timeout_s: float, seed: int) -> dict:
    """Start the listener process, publish until it has both messages, compare what it saw."""
    import rclpy
    from builtin_interfaces.msg import Time
    from mix3d_msgs.msg import Tensor
    from sensor_msgs.msg import Image

    rng = np.random.default_rng(seed)
    tensor = rng.standard_normal((4, 16, 32)).astype(np.float32)  # [V, P, C]
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)     # [H, W, 3]
    stamp = Time(sec=1_700_000_000 + seed, nanosec=123_456_789)

    listener = subprocess.Popen(
        [sys.executable, "-m", "mix3d_ros.graph.plumbing", "--role", "listener", "--timeout", str(timeout_s)],
        stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        assert listener.stdout is not None
        first = listener.stdout.readline()
        if not first or not json.loads(first).get("ready"):
            raise RuntimeError(f"listener did not start: {first!r}")
        rclpy.init()
        node = rclpy.create_node("mix3d_plumbing_talker")
        qos = qos_reliable(depth=10)
        pub_t = node.create_publisher(Tensor, TENSOR_TOPIC, qos)
        pub_i = node.create_publisher(Image, IMAGE_TOPIC, qos)
        msg_t = Tensor(name="plumbing", dtype=str(tensor.dtype), shape=list(tensor.shape),
                       data=tensor.tobytes())
        msg_t.header.stamp = stamp
        msg_i = Image(height=image.shape[0], width=image.shape[1], encoding="rgb8", is_bigendian=0,
                      step=image.shape[1] * 3, data=image.tobytes())
        msg_i.header.stamp = stamp
        deadline = time.monotonic() + timeout_s
        while listener.poll() is None and time.monotonic() < deadline:
            pub_t.publish(msg_t)
            pub_i.publish(msg_i)
            rclpy.spin_once(node, timeout_sec=0.1)
        out, _ = listener.communicate(timeout=max(1.0, deadline - time.monotonic() + 2))
        node.destroy_node()
        rclpy.shutdown()
    finally:
        if listener.poll() is None:
            listener.kill()
    received = json.loads(out.strip().splitlines()[-1])["received"]
    stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    expected = {
        "tensor": {"sha": _sha(tensor.tobytes()), "stamp_ns": stamp_ns, "name": "plumbing",
                   "dtype": "float32", "shape": list(tensor.shape)},
        "image": {"sha": _sha(image.tobytes()), "stamp_ns": stamp_ns, "encoding": "rgb8",
                  "shape": list(image.shape[:2])},
    }
    return {"ok": received == expected, "expected": expected, "received": received,
            "listener_pid": listener.pid, "talker_pid": os.getpid()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="plumbing_check", description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=["talker", "listener"], default="talker")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for delivery")
    parser.add_argument("--seed", type=int, default=0)
    args, _ros_args = parser.parse_known_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.role == "listener":
        return run_listener(args.timeout)
    result = run_talker(args.timeout, args.seed)
    print(json.dumps(result, indent=2))
    print("plumbing check " + ("PASSED" if result["ok"] else "FAILED") +
          f" (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, "
          f"discovery={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']})")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
