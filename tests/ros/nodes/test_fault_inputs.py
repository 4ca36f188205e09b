"""Hostile inputs into camera_node and policy_node (in-process, real rclpy on loopback): nothing
non-finite is ever published, joint states are mapped by name, stamps cannot latch the camera,
oversized / malformed inputs are rejected, and every case is counted on the node's diagnostics."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from mix3d_ros import transport as tr
from mix3d_ros.nodes.diagnostics import WARN
from mix3d_ros.graph.graph_tools import fake_observation, save_tiny_checkpoint, wait_until
from mix3d_ros.input_guard import WX250S_JOINTS

pytestmark = pytest.mark.ros
S = 1_000_000_000


class Harness:
    """rclpy initialised with node parameters; the node under test and a source node spun in a thread."""

    def __init__(self, params: dict):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        args = ["x", "--ros-args"]
        for k, v in params.items():
            args += ["-p", f"{k}:={v}"]
        rclpy.init(args=args)
        self.rclpy = rclpy
        self.src = rclpy.create_node("fault_src")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.src)
        self.lock = threading.Lock()
        self.got: dict[str, list] = {}
        self._stop = False
        self._thread = None

    def add(self, stage):
        self.stage = stage
        self.ex.add_node(stage.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop:
            self.ex.spin_once(timeout_sec=0.02)

    def listen(self, typename, topic, qos):
        self.got[topic] = []

        def cb(m):
            with self.lock:
                self.got[topic].append(m)
        tr.raw_subscription(self.src, typename, topic, cb, qos)

    def n(self, topic):
        with self.lock:
            return len(self.got[topic])

    def drops(self, cause):
        return self.stage.monitor.drops[cause]

    def close(self):
        self._stop = True
        if self._thread:
            self._thread.join(timeout=10)
        self.stage.destroy()
        self.src.destroy_node()
        self.rclpy.shutdown()


def _obs(stamp, names=WX250S_JOINTS, q=None, seed=0):
    good = fake_observation(stamp, seed=seed)
    imgs, views, q0 = tr.observation_arrays(good)
    q = q0 if q is None else q
    return tr.observation_msg(dict(zip(views, imgs)), stamp, joint_names=list(names), joint_positions=q), q0


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt") / "tiny"), seed=4)


@pytest.mark.slow
def test_policy_node_never_publishes_nonfinite_and_maps_joints_by_name(checkpoint):
    from mix3d_ros.nodes.policy_node import PolicyNode

    h = Harness({"checkpoint": checkpoint, "threads": 1, "noise_seed": 5, "instruction": "'put carrot on plate'",
                 "observation_topic": "/fi/obs", "action_topic": "/fi/chunk", "instruction_topic": "/fi/instr",
                 "max_instruction_chars": 200, "log_throttle": 0.0})
    try:
        h.listen(tr.TRAJECTORY, "/fi/chunk", tr.qos_reliable(10))
        obs_pub = tr.RawPublisher(h.src, tr.OBSERVATION, "/fi/obs", tr.qos_reliable(10))
        instr_pub = tr.RawPublisher(h.src, tr.STRING, "/fi/instr", tr.qos_reliable(1, latched=True))
        h.add(PolicyNode())
        node = h.stage
        wait_until(lambda: obs_pub.get_subscription_count() > 0, what="policy_node subscription")

        good, q = _obs(10 * S)
        obs_pub.publish(good)
        wait_until(lambda: h.n("/fi/chunk") == 1, what="first chunk")

        # NaN, inf, huge, missing and renamed joints: dropped and counted, no chunk
        perm = [5, 3, 0, 7, 1, 6, 2, 4]
        bad = [(WX250S_JOINTS, np.r_[np.nan, q[1:]], "nonfinite_input"),
               (WX250S_JOINTS, np.r_[q[:3], np.inf, q[4:]], "nonfinite_input"),
               (WX250S_JOINTS, np.r_[q[:1], 1e6, q[2:]], "out_of_limits"),
               (WX250S_JOINTS[:7], q[:7], "joint_names"),
               (("base",) + WX250S_JOINTS[1:], q, "joint_names")]
        for i, (names, pos, cause) in enumerate(bad):
            before = h.drops(cause)
            obs_pub.publish(_obs((11 + i) * S, names=names, q=pos)[0])
            wait_until(lambda: h.drops(cause) > before, what=f"{cause} counted")
        # reordered names, same stamp and noise: the same chunk as the ordered state
        obs_pub.publish(_obs(10 * S, names=[WX250S_JOINTS[i] for i in perm], q=q[perm])[0])
        wait_until(lambda: h.n("/fi/chunk") == 2, what="chunk of the reordered state")
        c0, c1 = (tr.deserialize(tr.serialize(m, tr.TRAJECTORY), tr.TRAJECTORY) for m in h.got["/fi/chunk"])
        np.testing.assert_array_equal(np.array([p.positions for p in c0.points]),
                                      np.array([p.positions for p in c1.points]))

        # a policy that produces NaN (finite inputs): the guard drops the chunk
        real = node.policy.denoise
        node.policy.denoise = lambda *a, **k: real(*a, **k) * float("nan")
        obs_pub.publish(_obs(20 * S)[0])
        wait_until(lambda: h.drops("nonfinite_output") == 1, what="nonfinite_output counted")
        node.policy.denoise = real

        # a 100 kB instruction is capped, warned about, and the node keeps its pace
        instr_pub.publish(tr.msg_type(tr.STRING)(data="put the carrot on the plate " * 4000))
        wait_until(lambda: h.drops("instruction_capped") == 1, what="instruction capped")
        assert len(node.instruction) <= 200
        t0 = time.monotonic()
        obs_pub.publish(_obs(21 * S)[0])
        wait_until(lambda: h.n("/fi/chunk") == 3, what="chunk after the long instruction")
        assert time.monotonic() - t0 < 30

        for m in h.got["/fi/chunk"]:
            assert np.all(np.isfinite([p.positions for p in m.points]))
        level, msg, values = node.monitor.status()
        assert level == WARN, msg
        assert values["drops_nonfinite_input"] == "2" and values["drops_out_of_limits"] == "1"
        assert values["drops_joint_names"] == "2" and values["drops_nonfinite_output"] == "1"
        assert values["drops_instruction_capped"] == "1" and values["drops_error"] == "0", values
    finally:
        h.close()


def _cam(extra=None):
    from mix3d_ros.nodes.camera_node import CameraNode

    # max_rate 0: these tests publish pairs faster than a camera does; thinning is tested on its own
    h = Harness({"sync_tolerance": 0.005, "image_size": 16, "observation_topic": "/fc/obs",
                 "image_topics": "['/fc/a', '/fc/b']", "joint_states_topic": "/fc/js", "log_throttle": 0.0,
                 "max_rate": 0.0, **(extra or {})})
    h.listen(tr.OBSERVATION, "/fc/obs", tr.qos_sensor())
    pubs = [tr.RawPublisher(h.src, tr.IMAGE, t, tr.qos_sensor()) for t in ("/fc/a", "/fc/b")]
    h.add(CameraNode())
    wait_until(lambda: all(p.get_subscription_count() for p in pubs), what="camera subscriptions")
    return h, pubs


IMG = np.full((20, 24, 3), 77, np.uint8)


def _pair(pubs, ta, tb=None, img=IMG):
    pubs[0].publish(tr.image_msg(img, ta) if isinstance(img, np.ndarray) else img)
    time.sleep(0.01)
    pubs[1].publish(tr.image_msg(img, ta if tb is None else tb) if isinstance(img, np.ndarray) else img)


def test_camera_stamps_cannot_latch(checkpoint):
    h, pubs = _cam()
    try:
        out = "/fc/obs"
        now = time.time_ns
        _pair(pubs, now())
        wait_until(lambda: h.n(out) == 1, what="first observation")
        # one future-stamped pair: dropped, counted; it never moves the gate
        _pair(pubs, now() + 3600 * S)
        wait_until(lambda: h.drops("future") == 2, what="future frames counted")
        for k in range(3):
            _pair(pubs, now())
            wait_until(lambda: h.n(out) == 2 + k, what=f"observation {k} after the future frame")
        level, msg, _ = h.stage.monitor.status()
        assert level == WARN and "future" in msg, msg
        # a pair 50 ms apart: skew, counted (once the partner is past the window)
        t = now()
        _pair(pubs, t, t + 50_000_000)
        wait_until(lambda: h.drops("skew") == 1, what="skewed pair counted")
        # an out-of-order (past) reference frame: stale, counted
        pubs[0].publish(tr.image_msg(IMG, t - 300_000_000))
        wait_until(lambda: h.drops("stale") == 1, what="stale frame counted")
        # a lone frame stamped an hour ago (a stray, a replayed or forged frame): dropped, never
        # published, and it does not make the node follow it as a new clock
        n = h.n(out)
        _pair(pubs, now() - 3600 * S)
        wait_until(lambda: h.drops("far_past") == 1, what="the stray old frame counted")
        _pair(pubs, now())
        wait_until(lambda: h.n(out) == n + 1, what="the next frame on the real clock")
        assert h.drops("clock_jump") == 0
        # the source restarts its clock (a respawned sim publishes from t = 0): after three frames
        # in a row on the new clock (the first two counted far_past) the sync follows it
        n = h.n(out)
        for k in range(3):
            _pair(pubs, 5 * S + k * 200_000_000)
        wait_until(lambda: h.n(out) == n + 1, what="observation on the restarted clock")
        assert h.drops("clock_jump") == 1 and h.drops("far_past") == 3
        _pair(pubs, 5 * S + 600_000_000)
        wait_until(lambda: h.n(out) == n + 2, what="next observation on the new clock")
    finally:
        h.close()


def test_camera_rejects_malformed_and_oversized_images():
    h, pubs = _cam({"max_image_pixels": 1000})
    try:
        out = "/fc/obs"
        cropped = tr.image_msg(np.zeros((40, 24, 3), np.uint8), 1 * S)
        cropped.height = 20  # the header claims half the rows it carries
        pubs[0].publish(cropped)
        wait_until(lambda: h.drops("bad_image") == 1, what="size mismatch rejected")
        empty = tr.msg_type(tr.IMAGE)(header=tr.header(2 * S), height=0, width=0, encoding="rgb8",
                               is_bigendian=0, step=0, data=np.zeros(0, np.uint8))
        pubs[1].publish(empty)
        wait_until(lambda: h.drops("bad_image") == 2, what="zero-size rejected")
        assert "zero-size image 0x0" in h.stage.monitor.last_error
        pubs[0].publish(tr.image_msg(np.zeros((40, 40, 3), np.uint8), 3 * S))  # 1600 px > 1000
        wait_until(lambda: h.drops("oversize") == 1, what="oversized image rejected")
        assert h.n(out) == 0 and h.drops("error") == 0
        _pair(pubs, 4 * S)  # good frames still go through
        wait_until(lambda: h.n(out) == 1, what="good observation")
    finally:
        h.close()


def test_camera_checks_joint_states_where_they_enter_the_graph():
    """A bad /joint_states is counted by camera_node on arrival (whatever the timing of the views),
    and observations carry no joint state until a good one comes: no stage acts on it."""
    h, pubs = _cam()
    try:
        out, js_pub = "/fc/obs", tr.RawPublisher(h.src, tr.JOINT_STATE, "/fc/js", tr.qos_sensor())
        wait_until(lambda: js_pub.get_subscription_count() > 0, what="joint-state subscription")
        q = np.zeros(8)

        def js(names, pos):
            js_pub.publish(tr.msg_type(tr.JOINT_STATE)(header=tr.header(1), name=list(names),
                                                       position=np.asarray(pos, float), velocity=np.zeros(0),
                                                       effort=np.zeros(0)))

        js(WX250S_JOINTS, q)
        time.sleep(0.2)
        _pair(pubs, time.time_ns())
        wait_until(lambda: h.n(out) == 1, what="observation with the good joint state")
        assert list(h.got[out][-1].joint_state.name) == list(WX250S_JOINTS)
        for names, pos, cause in [(WX250S_JOINTS, np.r_[np.nan, q[1:]], "nonfinite_input"),
                                  (WX250S_JOINTS, np.r_[1e6, q[1:]], "out_of_limits"),
                                  (WX250S_JOINTS[:7], q[:7], "joint_names")]:
            before = h.drops(cause)
            js(names, pos)
            wait_until(lambda: h.drops(cause) == before + 1, what=f"{cause} counted on arrival")
            n = h.n(out)
            _pair(pubs, time.time_ns())
            wait_until(lambda: h.n(out) == n + 1, what="the next observation")
            assert len(h.got[out][-1].joint_state.name) == 0       # no (stale or bad) joint state
        js(WX250S_JOINTS, q)
        time.sleep(0.2)
        n = h.n(out)
        _pair(pubs, time.time_ns())
        wait_until(lambda: h.n(out) == n + 1, what="observation after a good joint state")
        assert list(h.got[out][-1].joint_state.name) == list(WX250S_JOINTS)
    finally:
        h.close()
