"""sim_node's emergency stop (mix3d_ros.estop.EStopLink) over a real rclpy graph: the ~/estop
Trigger stops the arm within two control periods while chunks keep arriving, ~/estop_release
resumes; the latched /mix3d/estop stops a node that starts after the stop was engaged."""
from __future__ import annotations

import threading

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("mix3d_msgs.msg", reason="mix3d_msgs not built (colcon build in ros2_ws)")

from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from mix3d_core import contract  # noqa: E402
from mix3d_ros.qos_bridge import topic_qos  # noqa: E402

from sim_graph import DT, drive, sim_graph, wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SIM = dict(task="stack_blocks", seed=3, image_size=48, real_time_factor=2.0, max_steps=100000, diagnostics_period=0.25)


def _sway(k: int) -> np.ndarray:
    """A policy that never stops: 2 cm per period left and right, a second each way."""
    return np.array([[0.0, 0.02 if (k // 5) % 2 == 0 else -0.02, 0.0, 0, 0, 0, 1.0]] * 3)


class _Policy:
    """Chunks for every observation, in a thread, until closed."""

    def __init__(self, probe) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=drive, args=(probe, _sway, 10 ** 6, self.stop), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10.0)


def _arm(probe, t0: float, t1: float) -> tuple[float, float]:
    """Over the joint states stamped in [t0, t1]: the arm joints' largest travel (rad) and speed (rad/s)."""
    states = probe.joints_between(t0, t1)
    assert len(states) >= int((t1 - t0) / DT), f"only {len(states)} joint states in [{t0:.2f}, {t1:.2f}]"
    q = np.array([js.position[:6] for js in states])
    v = np.array([js.velocity[:6] for js in states])
    return float(np.ptp(q, axis=0).max()), float(np.abs(v).max())


def test_estop_service_stops_the_arm_and_release_resumes():
    with sim_graph(**SIM) as (sim, probe):
        probe.reset("stack_blocks", 3)
        policy = _Policy(probe)
        try:
            t = probe.now()
            probe.joints_after(t + 6 * DT)
            travel, _ = _arm(probe, t + 2 * DT, t + 6 * DT)
            assert travel > 0.02, f"the policy should move the arm (travel {travel:.4f} rad)"
            drops = probe.stats().get("safety_estop_drops", 0)

            res = probe.call(probe.estop_cli, Trigger.Request())
            assert res.success and "engaged" in res.message
            t_stop = sim.mode.stopped_at  # the sim time the stop took hold (between two control periods)
            probe.joints_after(t_stop + 8 * DT)
            travel, speed = _arm(probe, t_stop + 2 * DT, t_stop + 8 * DT)
            assert travel < 1e-3 and speed < 0.02, f"stopped arm: travel {travel:.5f} rad, speed {speed:.4f} rad/s"
            probe.wait_counted("safety_estop_drops", drops, "chunks while stopped")  # they kept coming
            wait_for(lambda: probe.stats().get("estop") is True and probe.diag().get("estop") == "engaged"
                     and probe.diag().get("_level") == 2, what="e-stop on ~/stats and /diagnostics (ERROR)")
            assert sim.chunk_executor.stats.accepted == probe.stats()["accepted"]
            wait_for(lambda: any(m.name == "sim_node" and "EMERGENCY STOP" in m.msg for m in list(probe.rosout)),
                     what="the e-stop on /rosout")

            res = probe.call(probe.release_cli, Trigger.Request())
            t_go = sim.sim_time
            assert res.success and "released" in res.message
            probe.joints_after(t_go + 8 * DT)
            travel, _ = _arm(probe, t_go + 2 * DT, t_go + 8 * DT)
            assert travel > 0.02, f"released, the arm should move again (travel {travel:.4f} rad)"
            wait_for(lambda: probe.diag().get("estop") == "released" and probe.diag().get("_level") == 0,
                     what="released on /diagnostics")
        finally:
            policy.close()


def test_latched_estop_stops_a_node_that_starts_later():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    operator = rclpy.create_node("operator", context=ctx)
    pub = operator.create_publisher(Bool, contract.ESTOP_TOPIC, topic_qos(contract.ESTOP_TOPIC))
    try:
        pub.publish(Bool(data=True))  # latched: kept for whoever subscribes later
        with sim_graph(**SIM) as (sim, probe):
            wait_for(lambda: sim.safety.estopped, what="the latched stop to reach the new node")
            probe.reset("stack_blocks", 3)
            policy = _Policy(probe)
            try:
                t = probe.now()
                probe.joints_after(t + 6 * DT)
                travel, _ = _arm(probe, t + DT, t + 6 * DT)
                assert travel < 1e-3 and sim.chunk_executor.stats.accepted == 0, travel
                probe.wait_counted("safety_estop_drops", 0, "chunks to a node started stopped")
                pub.publish(Bool(data=False))  # released on the topic, as ~/estop_release would
                wait_for(lambda: not sim.safety.estopped, what="release")
                t = probe.now()
                probe.joints_after(t + 8 * DT)
                assert _arm(probe, t + 2 * DT, t + 8 * DT)[0] > 0.02, "released, the arm should move"
            finally:
                policy.close()
    finally:
        pub.publish(Bool(data=False))
        operator.destroy_node()
        rclpy.shutdown(context=ctx)
