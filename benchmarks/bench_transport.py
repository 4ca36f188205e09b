"""Per-hop transport latency between two processes: fast path vs plain rclpy vs numpy memcpy.

A hop = a numpy array in the publishing process -> a numpy array (view) in the receiving process.
Payloads: a 150 KB rgb8 image (224x224x3, sensor_msgs/Image) and a 5 MB float32 tensor
(mix3d_msgs/Tensor). Modes:
  fast   rosbags CDR -> Publisher.publish(bytes) -> raw subscription -> rosbags parse (numpy view)
  plain  rclpy message (data=bytes) -> publish -> typed subscription -> numpy.frombuffer
  memcpy one numpy copy of the same bytes (the floor)
The sink stamps arrival with CLOCK_MONOTONIC (shared by processes on Linux) and acks each message,
so messages never queue. Also reported: the fast path's serialise + parse cost without DDS.
Prints one JSON object. Usage: python benchmarks/bench_transport.py [--iters 30]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from mix3d_ros import transport  # noqa: E402

MODES = tuple(os.environ.get("BENCH_MODES", "fast,plain").split(","))
PAYLOADS = {
    "image_150KB": (transport.IMAGE, (224, 224, 3), np.uint8),
    "tensor_5MB": (transport.TENSOR, (1, 1280, 1024), np.float32),  # [B, N, C]
}


def _topic(mode: str, payload: str) -> str:
    return f"/bench/{mode}/{payload}"


def _fast_msg(typename: str, arr: np.ndarray, t_ns: int):
    return transport.image_msg(arr, t_ns) if typename == transport.IMAGE else transport.tensor_msg(arr, "bench", t_ns)


def _plain_msg(typename: str, arr: np.ndarray, t_ns: int):
    cls = transport.rclpy_type(typename)
    if typename == transport.IMAGE:
        m = cls(height=arr.shape[0], width=arr.shape[1], encoding="rgb8", step=arr.shape[1] * 3,
                data=arr.tobytes())
    else:
        m = cls(name="bench", dtype=arr.dtype.name, shape=list(arr.shape), data=arr.tobytes())
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return m


def run_sink() -> int:
    import rclpy
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node("bench_transport_sink")
    qos = transport.qos_reliable(depth=2)
    ack = node.create_publisher(String, "/bench/ack", qos)

    def done(payload: str, mode: str, sent_ns: int, arr: np.ndarray) -> None:
        lat = time.monotonic_ns() - sent_ns
        ack.publish(String(data=json.dumps({"payload": payload, "mode": mode, "latency_ns": lat,
                                            "nbytes": int(arr.nbytes), "sum": float(arr.flat[-1])})))

    for payload, (typename, shape, dtype) in PAYLOADS.items():
        def on_fast(msg, payload=payload, typename=typename):
            arr = transport.image_array(msg) if typename == transport.IMAGE else transport.tensor_array(msg)
            done(payload, "fast", transport.stamp_ns(msg.header.stamp), arr)

        def on_plain(msg, payload=payload, typename=typename, dtype=dtype):
            arr = np.frombuffer(msg.data, dtype=np.dtype(dtype))
            done(payload, "plain", transport.stamp_ns(msg.header.stamp), arr)

        transport.raw_subscription(node, typename, _topic("fast", payload), on_fast, qos)
        node.create_subscription(transport.rclpy_type(typename), _topic("plain", payload), on_plain, qos)
    print("ready", flush=True)
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _stats(ns: list[int]) -> dict:
    a = np.asarray(ns, dtype=np.float64) / 1e6
    return {"median_ms": round(float(np.median(a)), 4), "p90_ms": round(float(np.percentile(a, 90)), 4),
            "n": int(a.size)}


def run_bench(iters: int, warmup: int = 3) -> dict:
    import rclpy
    from std_msgs.msg import String

    sink = subprocess.Popen([sys.executable, __file__, "--role", "sink"], stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE, text=True)
    try:
        assert sink.stdout is not None and sink.stdout.readline().strip() == "ready"
        rclpy.init()
        node = rclpy.create_node("bench_transport_source")
        qos = transport.qos_reliable(depth=2)
        acks: list[dict] = []
        node.create_subscription(String, "/bench/ack", lambda m: acks.append(json.loads(m.data)), qos)
        pubs = {}
        for payload, (typename, _, _) in PAYLOADS.items():
            pubs["fast", payload] = transport.RawPublisher(node, typename, _topic("fast", payload), qos)
            pubs["plain", payload] = node.create_publisher(transport.rclpy_type(typename), _topic("plain", payload), qos)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
            rclpy.spin_once(node, timeout_sec=0.05)
        rng = np.random.default_rng(0)
        result: dict = {}
        for payload, (typename, shape, dtype) in PAYLOADS.items():
            arr = (rng.integers(0, 256, shape) if dtype == np.uint8 else rng.standard_normal(shape)).astype(dtype)
            dst = np.empty_like(arr)
            copies = []
            for _ in range(iters + warmup):
                t0 = time.monotonic_ns()
                np.copyto(dst, arr)
                copies.append(time.monotonic_ns() - t0)
            local = []
            for _ in range(iters + warmup):
                t0 = time.monotonic_ns()
                raw = transport.serialize(_fast_msg(typename, arr, t0), typename)
                m = transport.deserialize(raw, typename)
                _ = transport.image_array(m) if typename == transport.IMAGE else transport.tensor_array(m)
                local.append(time.monotonic_ns() - t0)
            entry = {"bytes": int(arr.nbytes), "memcpy": _stats(copies[warmup:]),
                     "fast_serialize_parse_no_dds": _stats(local[warmup:])}
            for mode in MODES:
                lats = []
                for i in range(iters + warmup):
                    acks.clear()
                    t0 = time.monotonic_ns()
                    msg = (_fast_msg if mode == "fast" else _plain_msg)(typename, arr, t0)
                    pubs[mode, payload].publish(msg)
                    end = time.monotonic() + 5
                    while not acks and time.monotonic() < end:
                        rclpy.spin_once(node, timeout_sec=0.01)
                    if not acks:
                        raise RuntimeError(f"{mode} {payload}: no ack within 5 s")
                    a = acks[0]
                    assert a["nbytes"] == arr.nbytes and a["sum"] == float(arr.flat[-1]), a
                    if i >= warmup:
                        lats.append(a["latency_ns"])
                entry[mode] = _stats(lats)
            mc = entry["memcpy"]["median_ms"]
            entry["ratio_fast_over_memcpy"] = round(entry["fast"]["median_ms"] / mc, 2)
            entry["ratio_plain_over_memcpy"] = round(entry["plain"]["median_ms"] / mc, 2)
            entry["ratio_fast_no_dds_over_memcpy"] = round(entry["fast_serialize_parse_no_dds"]["median_ms"] / mc, 2)
            entry["speedup_fast_over_plain"] = round(entry["plain"]["median_ms"] / entry["fast"]["median_ms"], 2)
            result[payload] = entry
        node.destroy_node()
        rclpy.shutdown()
    finally:
        if sink.stdin:
            sink.stdin.close()
        sink.terminate()
        sink.wait(timeout=10)
    big = result["tensor_5MB"]
    result["goal_fast_within_3x_memcpy_ge_1MB"] = bool(big["ratio_fast_over_memcpy"] <= 3.0)
    result["rmw"] = os.environ.get("RMW_IMPLEMENTATION", "default")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=["bench", "sink"], default="bench")
    parser.add_argument("--iters", type=int, default=30)
    args = parser.parse_args()
    if args.role == "sink":
        return run_sink()
    print(json.dumps(run_bench(args.iters), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
