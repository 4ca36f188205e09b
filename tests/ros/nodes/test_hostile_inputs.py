"""Inputs a hostile or broken environment sends, into camera_node and the policy stages
(in-process, real rclpy on loopback): a thumbnail-sized view, a frame stamped an hour ago, control
and bidirectional characters in the instruction, a flood of frames, and a bad joint state that
must be counted once, where it entered the graph."""
from __future__ import annotations

import time

import numpy as np
import pytest

from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import wait_until
from mix3d_ros.input_guard import WX250S_JOINTS

from test_fault_inputs import IMG, S, Harness, _cam, _obs, _pair, checkpoint  # noqa: F401 - fixture

pytestmark = pytest.mark.ros


def _chunk_stamps(h, topic):
    with h.lock:
        return [tr.stamp_ns(m.header.stamp) for m in h.got[topic]]


def _policy(checkpoint, extra=None):
    from mix3d_ros.nodes.policy_node import PolicyNode

    h = Harness({"checkpoint": checkpoint, "threads": 1, "noise_seed": 5, "instruction": "'put carrot on plate'",
                 "observation_topic": "/hi/obs", "action_topic": "/hi/chunk", "instruction_topic": "/hi/instr",
                 "input": "observation", "log_throttle": 0.0, **(extra or {})})
    h.listen(tr.TRAJECTORY, "/hi/chunk", tr.qos_reliable(50))
    obs_pub = tr.RawPublisher(h.src, tr.OBSERVATION, "/hi/obs", tr.qos_reliable(50))
    h.add(PolicyNode())
    wait_until(lambda: obs_pub.get_subscription_count() > 0, what="policy_node subscription")
    return h, obs_pub


def test_camera_drops_views_below_the_minimum_size():
    """An 8x8 view is not enlarged into an observation: dropped and counted (undersize); views at
    or above min_image_size (16 px) still go through."""
    h, pubs = _cam()
    try:
        _pair(pubs, 1 * S, img=np.zeros((8, 8, 3), np.uint8))
        wait_until(lambda: h.drops("undersize") == 2, what="both 8x8 views counted")
        assert h.n("/fc/obs") == 0 and "8x8" in h.stage.monitor.last_error
        _pair(pubs, 2 * S)  # 24x20
        wait_until(lambda: h.n("/fc/obs") == 1, what="a good observation after them")
    finally:
        h.close()


def test_camera_thins_a_flood_to_max_rate():
    """40 synchronised pairs 5 ms apart in stamp time (a 200 Hz camera) leave camera_node as at
    most one observation per 1/max_rate of stamps; the rest are counted as decimated."""
    h, pubs = _cam({"max_rate": 10.0})
    try:
        t0 = 1 * S
        for k in range(40):
            _pair(pubs, t0 + k * 5_000_000)
        time.sleep(1.0)
        published = _chunk_stamps(h, "/fc/obs")
        assert 1 <= len(published) <= 3, published  # 0.2 s of stamps at 10 Hz
        assert h.drops("decimated") >= 10
        assert all(b - a >= 100_000_000 for a, b in zip(published, published[1:]))
        _pair(pubs, t0 + S)  # a second later in stamp time: published as always
        wait_until(lambda: h.n("/fc/obs") == len(published) + 1, what="the next observation")
    finally:
        h.close()


@pytest.mark.slow
def test_policy_node_never_acts_on_a_frame_an_hour_old(checkpoint):
    """An observation stamped an hour before the newest is dropped (far_past) and produces no
    chunk; no chunk ever carries a stamp older than one the node has already acted on."""
    h, obs_pub = _policy(checkpoint)
    try:
        base = 7200 * S
        obs_pub.publish(_obs(base)[0])
        wait_until(lambda: h.n("/hi/chunk") == 1, what="first chunk")
        obs_pub.publish(_obs(base - 3600 * S)[0])
        wait_until(lambda: h.stage.monitor.drops["far_past"] == 1, what="the hour-old frame counted")
        obs_pub.publish(_obs(base + S // 5)[0])
        wait_until(lambda: h.n("/hi/chunk") == 2, what="the next chunk on the real clock")
        assert _chunk_stamps(h, "/hi/chunk") == [base, base + S // 5]
        assert h.stage.monitor.drops["clock_jump"] == 0
    finally:
        h.close()


@pytest.mark.slow
def test_policy_node_strips_control_and_bidi_characters_from_the_instruction(checkpoint):
    h, _ = _policy(checkpoint)
    try:
        pub = tr.RawPublisher(h.src, tr.STRING, "/hi/instr", tr.qos_reliable(1, latched=True))
        pub.publish(tr.msg_type(tr.STRING)(data="put the\u202e carrot\x07 on\tthe plate\u2066"))
        wait_until(lambda: h.stage.monitor.drops["instruction_control_chars"] == 1, what="control chars counted")
        assert h.stage.instruction == "put the carrot on the plate"
    finally:
        h.close()


def _policy_topics(checkpoint, prefix):
    from mix3d_ros.nodes.policy_node import PolicyNode

    h = Harness({"checkpoint": checkpoint, "threads": 1, "action_topic": f"{prefix}/chunk", "input": "topics",
                 "image_topics": f"['{prefix}/a', '{prefix}/b']", "joint_states_topic": f"{prefix}/js",
                 "sync_tolerance": 0.005, "log_throttle": 0.0})
    h.listen(tr.TRAJECTORY, f"{prefix}/chunk", tr.qos_reliable(50))
    pubs = [tr.RawPublisher(h.src, tr.IMAGE, f"{prefix}/{v}", tr.qos_sensor()) for v in "ab"]
    js_pub = tr.RawPublisher(h.src, tr.JOINT_STATE, f"{prefix}/js", tr.qos_sensor())
    h.add(PolicyNode())
    wait_until(lambda: js_pub.get_subscription_count() and all(p.get_subscription_count() for p in pubs),
               what="policy_node subscriptions")
    return h, pubs, js_pub


def _joints(js_pub, q):
    js_pub.publish(tr.msg_type(tr.JOINT_STATE)(header=tr.header(1), name=list(WX250S_JOINTS), position=q,
                                               velocity=np.zeros(0), effort=np.zeros(0)))


@pytest.mark.slow
def test_policy_node_does_not_queue_a_camera_flood(checkpoint):
    """30 synchronised pairs 5 ms apart (a 200 Hz camera) do not become 30 inferences: the views
    are thinned to max_rate where they enter and the policy runs on the newest it holds; a frame
    after the flood gets its chunk at once."""
    h, pubs, js_pub = _policy_topics(checkpoint, "/hf")
    try:
        _joints(js_pub, np.zeros(8))
        time.sleep(0.3)
        img = np.full((32, 32, 3), 50, np.uint8)
        for k in range(30):
            _pair(pubs, 10 * S + k * 5_000_000, img=img)
        time.sleep(2.0)
        flood = _chunk_stamps(h, "/hf/chunk")
        assert 1 <= len(flood) <= 6, flood  # 0.15 s of stamps at max_rate 30 Hz
        # (best effort: DDS may drop some of the flood before the node sees it; what reaches it is thinned)
        assert h.stage.monitor.drops["decimated"] >= 1
        t0 = time.monotonic()
        _pair(pubs, 11 * S, img=img)
        wait_until(lambda: _chunk_stamps(h, "/hf/chunk")[-1] == 11 * S, timeout=30, what="the chunk after the flood")
        assert time.monotonic() - t0 < 5.0
    finally:
        h.close()


@pytest.mark.slow
def test_a_joint_state_dropped_upstream_is_not_counted_again_downstream(checkpoint):
    """camera_node attaches no joint state while the robot's is bad (it counted it on arrival):
    action_node counts such an observation as upstream_dropped, not as a bad joint state of its
    own, and geometry_node (which does not use joints) computes its tokens as usual."""
    from mix3d_ros.nodes.action_node import ActionNode
    from mix3d_ros.nodes.geometry_node import GeometryNode

    for cls, uses_joints in ((ActionNode, True), (GeometryNode, False)):
        h = Harness({"checkpoint": checkpoint, "threads": 1, "observation_topic": "/hj/obs",
                     "geometry_topic": "/hj/geo", "log_throttle": 0.0})
        try:
            h.listen(tr.TENSOR, "/hj/geo", tr.qos_reliable(10))
            pub = tr.RawPublisher(h.src, tr.OBSERVATION, "/hj/obs", tr.qos_sensor())
            h.add(cls())
            wait_until(lambda: pub.get_subscription_count() > 0, what=f"{cls.NAME} subscription")
            stripped = _obs(3 * S, names=(), q=np.zeros(0))[0]
            for _ in range(50):  # best effort: publish until it is seen
                pub.publish(stripped)
                time.sleep(0.05)
                if h.stage.monitor.drops["upstream_dropped"] or h.n("/hj/geo"):
                    break
            drops = dict(h.stage.monitor.drops)
            assert drops.get("joint_names", 0) == 0 and drops.get("error", 0) == 0, drops
            if uses_joints:
                assert drops.get("upstream_dropped", 0) >= 1, drops
            else:
                assert h.n("/hj/geo") >= 1 and drops.get("upstream_dropped", 0) == 0, drops
        finally:
            h.close()


@pytest.mark.slow
def test_policy_node_counts_a_bad_joint_state_once(checkpoint):
    """With its own camera and joint-state topics (input: topics), policy_node counts a NaN joint
    state once, on arrival, and does not count the views that then find no valid state."""
    h, pubs, js_pub = _policy_topics(checkpoint, "/hk")
    try:
        _joints(js_pub, np.r_[np.nan, np.zeros(7)])
        wait_until(lambda: h.stage.monitor.drops["nonfinite_input"] == 1, what="the NaN state counted")
        img = np.full((32, 32, 3), 50, np.uint8)
        for k in range(3):
            _pair(pubs, (5 + k) * S, img=img)
        time.sleep(1.0)
        drops = {k: v for k, v in h.stage.monitor.drops.items() if v}
        assert drops == {"nonfinite_input": 1}, drops
        assert h.n("/hk/chunk") == 0
    finally:
        h.close()
