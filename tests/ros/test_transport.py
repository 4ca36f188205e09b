"""Fast transport: rosbags CDR <-> raw rclpy publishes round-trip tensors and images exactly."""
from __future__ import annotations

import time

import numpy as np
import pytest

from mix3d_ros import transport as tr

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("dtype", ["float32", "float16", "float64", "int64", "uint8", "bool", "int32"])
def test_tensor_roundtrip_exact(dtype):
    rng = np.random.default_rng(0)
    a = (rng.standard_normal((2, 5, 7)) * 100).astype(dtype)  # [B, P, C]
    msg = tr.tensor_msg(a, "geometry", 1_700_000_000_123_456_789, frame_id="f")
    back = tr.deserialize(tr.serialize(msg, tr.TENSOR), tr.TENSOR)
    b = tr.tensor_array(back)
    assert b.dtype == a.dtype and b.shape == a.shape
    assert np.array_equal(a, b)
    assert tr.stamp_ns(back.header.stamp) == 1_700_000_000_123_456_789
    assert back.name == "geometry" and back.header.frame_id == "f"


def test_received_arrays_are_views_of_the_wire_bytes():
    a = np.arange(4096, dtype=np.float32).reshape(64, 64)  # [H, W]
    raw = tr.serialize(tr.tensor_msg(a, "x", 5), tr.TENSOR)
    b = tr.tensor_array(tr.deserialize(raw, tr.TENSOR))
    assert not b.flags.owndata and not b.flags.writeable  # zero-copy view, read-only
    assert np.shares_memory(b, np.frombuffer(raw, dtype=np.uint8))


def test_scalar_empty_noncontiguous_and_bfloat16():
    torch = pytest.importorskip("torch")
    for a in (np.float32(3.5).reshape(()), np.zeros((0, 3), np.float32),
              np.arange(24, dtype=np.float64).reshape(4, 6).T):  # transposed = non-contiguous
        b = tr.tensor_array(tr.deserialize(tr.serialize(tr.tensor_msg(a, "t", 0), tr.TENSOR), tr.TENSOR))
        assert b.shape == a.shape and np.array_equal(a, b)
    t = torch.randn(3, 4).to(torch.bfloat16)
    arr, name = tr.from_torch(t)
    assert name == "bfloat16"
    msg = tr.deserialize(tr.serialize(tr.tensor_msg(arr, "bf", 0, dtype=name), tr.TENSOR), tr.TENSOR)
    back = tr.to_torch(tr.tensor_array(msg), msg.dtype)
    assert back.dtype == torch.bfloat16 and torch.equal(back, t)


def test_bad_tensor_is_a_clear_error():
    msg = tr.tensor_msg(np.zeros((2, 3), np.float32), "geo", 0)
    msg.shape = np.asarray([2, 4], dtype=np.uint32)
    with pytest.raises(ValueError, match="geo.*24 bytes"):
        tr.tensor_array(msg)
    msg.dtype = "complex_nonsense"
    with pytest.raises(ValueError, match="unknown dtype"):
        tr.tensor_array(msg)


def test_images_and_observation_roundtrip():
    rng = np.random.default_rng(1)
    views = {"primary": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
             "wrist": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)}
    msg = tr.observation_msg(views, 42_000_000_001, joint_names=["a", "b"], joint_positions=[0.5, -1.0])
    back = tr.deserialize(tr.serialize(msg, tr.OBSERVATION), tr.OBSERVATION)
    imgs, names, q = tr.observation_arrays(back)
    assert names == ["primary", "wrist"] and imgs.shape == (2, 24, 32, 3)  # [V, H, W, 3]
    assert np.array_equal(imgs[0], views["primary"]) and np.array_equal(imgs[1], views["wrist"])
    assert np.array_equal(q, [0.5, -1.0]) and tr.stamp_ns(back.header.stamp) == 42_000_000_001
    # other encodings and padded rows convert to RGB
    bgr = tr.image_msg(views["primary"], 0)
    bgr.encoding, bgr.data = "bgr8", np.ascontiguousarray(views["primary"][..., ::-1]).reshape(-1)
    assert np.array_equal(tr.image_array(bgr), views["primary"])
    padded = tr.image_msg(views["wrist"], 0)
    rows = np.zeros((24, 32 * 3 + 4), np.uint8)
    rows[:, : 32 * 3] = views["wrist"].reshape(24, -1)
    padded.step, padded.data = 32 * 3 + 4, rows.reshape(-1)
    assert np.array_equal(tr.image_array(padded), views["wrist"])
    with pytest.raises(ValueError, match="encoding"):
        padded.encoding = "yuv422"
        tr.image_array(padded)


def _spin_until(executor, pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return pred()


def test_raw_publish_interoperates_with_plain_rclpy():
    """Fast path on one side, plain rclpy messages on the other, both directions, over DDS."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    try:
        a, b = rclpy.create_node("tr_a"), rclpy.create_node("tr_b")
        ex = SingleThreadedExecutor()
        ex.add_node(a)
        ex.add_node(b)
        arr = np.random.default_rng(2).standard_normal((3, 1000)).astype(np.float32)  # [N, C]
        got_plain, got_raw, bad = [], [], []
        qos = tr.qos_reliable(depth=5)
        b.create_subscription(tr.rclpy_type(tr.TENSOR), "/t_fast", got_plain.append, qos)
        tr.raw_subscription(b, tr.TENSOR, "/t_plain", got_raw.append, qos)
        tr.raw_subscription(b, tr.TENSOR, "/t_bad", got_raw.append, qos,
                            on_error=lambda exc, raw: bad.append(exc))
        fast = tr.RawPublisher(a, tr.TENSOR, "/t_fast", qos)
        plain = a.create_publisher(tr.rclpy_type(tr.TENSOR), "/t_plain", qos)
        wrong = a.create_publisher(tr.rclpy_type(tr.TENSOR), "/t_bad", qos)
        assert _spin_until(ex, lambda: fast.get_subscription_count() and plain.get_subscription_count()
                           and wrong.get_subscription_count())
        fast.publish(tr.tensor_msg(arr, "fast", 7))
        m = tr.rclpy_type(tr.TENSOR)(name="plain", dtype="float32", shape=list(arr.shape), data=arr.tobytes())
        m.header.stamp.sec, m.header.stamp.nanosec = 1, 2
        plain.publish(m)
        wrong.publish(b"\x07\x07garbage")  # not CDR: the subscriber must log, count and carry on
        assert _spin_until(ex, lambda: got_plain and got_raw and bad)
        p = got_plain[0]
        assert p.name == "fast" and list(p.shape) == [3, 1000]
        assert np.array_equal(np.frombuffer(bytes(p.data), np.float32).reshape(3, 1000), arr)
        r = got_raw[0]
        assert r.name == "plain" and tr.stamp_ns(r.header.stamp) == 1_000_000_002
        assert np.array_equal(tr.tensor_array(r), arr)
        a.destroy_node()
        b.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_destroyed_publisher_leaves_its_node_spinnable():
    """A RawPublisher destroyed while its node lives (a link torn down at run time): the node's
    executor keeps spinning and delivering; the publisher's event handlers do not stay behind."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    try:
        node = rclpy.create_node("tr_destroy")
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        got, qos = [], tr.qos_reliable(depth=5)
        tr.raw_subscription(node, tr.STRING, "/t_destroy", lambda m: got.append(m.data), qos)
        gone = tr.RawPublisher(node, tr.STRING, "/t_gone", qos)
        gone.destroy()
        pub = tr.RawPublisher(node, tr.STRING, "/t_destroy", qos)
        pub.publish(tr.msg_type(tr.STRING)(data="after"))
        assert _spin_until(ex, lambda: got) and got == ["after"]
        node.destroy_node()
    finally:
        rclpy.shutdown()
