"""The rclpy QoS the nodes use is the contract's (mix3d_core.contract.qos through
mix3d_ros.qos_bridge.to_rclpy), checked on the publishers of a live sim node and over discovery."""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("mix3d_msgs.msg", reason="mix3d_msgs not built (colcon build in ros2_ws)")

from rclpy.qos import QoSDurabilityPolicy, QoSReliabilityPolicy, qos_profile_sensor_data  # noqa: E402

from mix3d_core import contract  # noqa: E402
from mix3d_ros import transport as tr  # noqa: E402
from mix3d_ros.qos_bridge import stored_qos, to_rclpy, topic_qos  # noqa: E402

pytestmark = [pytest.mark.ros]


def test_converted_profiles_match_ros_conventions():
    assert to_rclpy(contract.qos.SENSOR_DATA) == qos_profile_sensor_data == tr.qos_sensor()
    assert tr.qos_reliable(1) == topic_qos(contract.ACTION_TOPIC)
    latched = topic_qos(contract.INSTRUCTION_TOPIC)
    assert latched.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1
    clock = topic_qos(contract.CLOCK_TOPIC)
    assert clock.reliability == QoSReliabilityPolicy.RELIABLE and clock.depth == 1
    assert to_rclpy(contract.qos.to_bag(contract.qos.EPISODE)) == topic_qos(contract.EPISODE_TOPIC)
    assert topic_qos(contract.EXECUTED_ACTION_TOPIC, depth=3).depth == 3
    # what the recorder stores from a discovered profile is the contract's again
    assert contract.qos.from_bag(stored_qos(topic_qos(contract.EPISODE_TOPIC), contract.EPISODE_TOPIC)) \
        == contract.qos.EPISODE


def test_sim_node_publishes_with_the_contract_qos():
    from sim_bridge.ros.sim_node import SimNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    sim = SimNode(context=ctx, image_size=32, real_time_factor=0.0)
    probe = rclpy.create_node("contract_qos_probe", context=ctx)
    try:
        want_topics = {contract.CLOCK_TOPIC, contract.JOINT_STATES_TOPIC, contract.EPISODE_TOPIC,
                       contract.INSTRUCTION_TOPIC, contract.EXECUTED_ACTION_TOPIC,
                       contract.image_topic("primary"), contract.camera_info_topic("primary")}
        assert want_topics <= set(sim.wire.pubs)
        for topic, pub in sim.wire.pubs.items():
            assert pub.pub.qos_profile == topic_qos(topic), topic
        assert sim.wire.stats_pub.pub.qos_profile == topic_qos(contract.SIM_STATS_TOPIC)
        # and over DDS discovery (what another process sees; depth is not discovered)
        deadline = time.monotonic() + 10.0
        infos = []
        while not infos and time.monotonic() < deadline:
            infos = probe.get_publishers_info_by_topic(contract.CLOCK_TOPIC)
            time.sleep(0.05)
        assert infos, "the sim node's /clock publisher was not discovered"
        want = topic_qos(contract.CLOCK_TOPIC)
        assert infos[0].qos_profile.reliability == want.reliability
        assert infos[0].qos_profile.durability == want.durability
        subs = [s for s in sim.subscriptions if s.topic_name == contract.ACTION_TOPIC]
        assert subs and subs[0].qos_profile == topic_qos(contract.ACTION_TOPIC)
    finally:
        probe.destroy_node()
        sim.destroy_node()
        rclpy.shutdown(context=ctx)
