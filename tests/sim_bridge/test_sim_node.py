"""sim_node over a real rclpy graph on loopback: pixels, chunk execution, stale drops, watchdog.

The probe commands as a policy node does (the contract codec's chunks as raw CDR) and listens with
plain rclpy subscriptions, so the sim's messages are checked as any ROS subscriber reads them."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("mix3d_msgs.msg", reason="mix3d_msgs not built (colcon build in ros2_ws)")

from mix3d_msgs.msg import EpisodeEvent  # noqa: E402
from mix3d_msgs.srv import GetEpisodeStatus, ResetEpisode  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, qos_profile_sensor_data  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402

from mix3d_core import contract  # noqa: E402
from mix3d_ros.transport import RawPublisher  # noqa: E402
from sim_bridge.env import SimEnv  # noqa: E402
from sim_bridge.ros.sim_node import SimNode  # noqa: E402
from sim_bridge.types import EE_ACTION_NAMES  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]
DT = 0.2


def from_time(stamp) -> float:
    return contract.stamp_ns(stamp) / 1e9


def chunk_msg(actions: np.ndarray, t_obs: float):
    """[T, 7] end-effector actions at spacing DT, stamped with the observation at `t_obs` s."""
    return contract.action_chunk_msg(actions, int(round(t_obs * 1e9)), DT, EE_ACTION_NAMES)


def wait_for(pred, timeout: float = 20.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Probe:
    """The policy side of the graph: a separate node that listens and commands over DDS."""

    def __init__(self, node) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.images: list[Image] = []
        self.joints: list[JointState] = []
        self.events: list[EpisodeEvent] = []
        node.create_subscription(Image, "/camera/primary/image_raw", self._add(self.images), qos_profile_sensor_data)
        node.create_subscription(JointState, "/joint_states", self._add(self.joints), qos_profile_sensor_data)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(EpisodeEvent, "/mix3d/episode", self._add(self.events), latched)
        self.rosout: list[Log] = []
        node.create_subscription(Log, "/rosout", self._add(self.rosout), latched)
        self.chunks = RawPublisher(node, contract.TRAJECTORY, "/mix3d/action_chunk",
                                   QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.reset_cli = node.create_client(ResetEpisode, "/sim_node/reset")
        self.status_cli = node.create_client(GetEpisodeStatus, "/sim_node/status")

    def _add(self, bucket):
        def cb(msg):
            with self.lock:
                bucket.append(msg)
        return cb

    def call(self, cli, req):
        assert cli.wait_for_service(timeout_sec=20.0), f"service {cli.srv_name} not available"
        fut = cli.call_async(req)
        wait_for(fut.done, what=f"{cli.srv_name} response")
        return fut.result()

    def latest_joints(self) -> JointState:
        with self.lock:
            return self.joints[-1]

    def joints_after(self, t: float) -> JointState:
        return wait_for(lambda: next((m for m in reversed(self.joints) if from_time(m.header.stamp) >= t), None),
                        what=f"joint_states after {t}")


@pytest.fixture(scope="module")
def graph():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    # executing happens on the sim clock; 2x real time keeps the test short on a loaded 2-core box
    sim = SimNode(context=ctx, task="stack_blocks", seed=3, image_size=64, real_time_factor=2.0,
                  stale_threshold=1.0, watchdog_timeout=1.5, max_steps=100000, max_blind_steps=0)
    probe_node = rclpy.create_node("sim_probe", context=ctx)
    probe = Probe(probe_node)
    executor = MultiThreadedExecutor(num_threads=3, context=ctx)
    executor.add_node(sim)
    executor.add_node(probe_node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    sim.start()
    twin = SimEnv(sim.cfg)  # same config, this thread: the reference renderer and kinematics
    wait_for(lambda: len(probe.joints) > 3, what="first joint_states")
    yield sim, probe, twin
    twin.close()
    executor.shutdown()
    sim.destroy_node()
    probe_node.destroy_node()
    rclpy.shutdown(context=ctx)


def _reset(probe: Probe, task: str, seed: int) -> float:
    res = probe.call(probe.reset_cli, ResetEpisode.Request(task=task, seed=seed))
    assert res.success, res.message
    start = wait_for(lambda: next((e for e in probe.events if e.episode_id == res.episode_id
                                   and e.event == EpisodeEvent.START), None), what="START event")
    return from_time(start.header.stamp)


def _ee(twin: SimEnv, js: JointState) -> np.ndarray:
    return twin.controller.fk(np.array(js.position[:6]))[0]


def test_published_pixels_match_env_render(graph):
    sim, probe, twin = graph
    t0 = _reset(probe, "carrot_on_plate", 11)
    msg = wait_for(lambda: next((m for m in list(probe.images) if from_time(m.header.stamp) >= t0 + 1e-6), None),
                   what="an image of the new episode")
    k = int(round((from_time(msg.header.stamp) - t0) / DT))
    obs = twin.reset("carrot_on_plate", 11)
    for _ in range(k):  # no chunk was sent: the node held position with the gripper open
        obs, _, _ = twin.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert msg.encoding == "rgb8"
    np.testing.assert_array_equal(contract.image_to_rgb(msg), obs.images["primary"])
    status = probe.call(probe.status_cli, GetEpisodeStatus.Request())
    assert status.task == "carrot_on_plate" and status.seed == 11 and not status.done
    assert status.instruction == "put carrot on plate"


def test_executes_chunk(graph):
    sim, probe, twin = graph
    _reset(probe, "stack_blocks", 3)
    before = probe.joints_after(from_time(probe.latest_joints().header.stamp) + DT)
    p0 = _ee(twin, before)
    accepted = sim.chunk_executor.stats.accepted
    actions = np.tile([0.02, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0], (5, 1))
    probe.chunks.publish(chunk_msg(actions, from_time(before.header.stamp)))
    wait_for(lambda: sim.chunk_executor.stats.accepted > accepted, what="chunk accepted")
    wait_for(lambda: not sim.chunk_executor.active, what="chunk finished")
    after = probe.joints_after(from_time(probe.latest_joints().header.stamp) + 2 * DT)
    moved = _ee(twin, after) - p0
    np.testing.assert_allclose(moved, [0.10, 0.0, 0.05], atol=0.012)


def test_drops_stale_chunk(graph):
    sim, probe, twin = graph
    t0 = _reset(probe, "stack_blocks", 3)
    newest = probe.joints_after(t0 + 1.5)  # let the sim run past the stale threshold
    dropped = sim.chunk_executor.stats.dropped_stale
    actions = np.tile([0.03, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (5, 1))
    probe.chunks.publish(chunk_msg(actions, t0))
    wait_for(lambda: sim.chunk_executor.stats.dropped_stale > dropped, what="stale chunk counted")
    # the warning is in the ROS log (/rosout), under its own cause (issue 22, defect 7)
    wait_for(lambda: any(m.name == "sim_node.stale_chunk" and "stale action chunk" in m.msg
                         for m in list(probe.rosout)), what="stale-chunk warning on /rosout")
    later = probe.joints_after(from_time(newest.header.stamp) + 6 * DT)
    assert np.linalg.norm(_ee(twin, later) - _ee(twin, newest)) < 0.004


def _moved_then_drift(probe, twin, before, settle_ticks: int) -> tuple[float, float]:
    """After a hold: x travelled since `before` (m), and how far the gripper drifted over the
    next `settle_ticks` control periods (m)."""
    held = probe.joints_after(from_time(probe.latest_joints().header.stamp) + 2 * DT)
    later = probe.joints_after(from_time(held.header.stamp) + settle_ticks * DT)
    return (float(_ee(twin, held)[0] - _ee(twin, before)[0]),
            float(np.linalg.norm(_ee(twin, later) - _ee(twin, held))))


def test_holds_position_after_watchdog(graph):
    sim, probe, twin = graph
    _reset(probe, "stack_blocks", 3)
    before = probe.joints_after(from_time(probe.latest_joints().header.stamp) + DT)
    trips = sim.chunk_executor.stats.watchdog_trips
    actions = np.tile([0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (20, 1))  # 4 s of motion, watchdog 1.5 s
    probe.chunks.publish(chunk_msg(actions, from_time(before.header.stamp)))
    wait_for(lambda: sim.chunk_executor.stats.watchdog_trips > trips, what="watchdog trip")
    moved, drift = _moved_then_drift(probe, twin, before, settle_ticks=5)
    assert 0.04 <= moved <= 0.11, f"moved {moved:.3f} m: expected only the ticks before the watchdog"
    assert drift < 0.003, "arm must hold after the watchdog"


def test_blind_horizon_stops_an_old_plan(graph):
    """Issue 22 (defect 6): when the chunk stream stops, the arm moves at most max_blind_steps
    control periods (the live default is 2), not the rest of a 16-step plan."""
    from sim_bridge.ros.params import SIM_PARAMS

    assert SIM_PARAMS["max_blind_steps"][0] == 2
    sim, probe, twin = graph
    _reset(probe, "stack_blocks", 3)
    sim.chunk_executor.max_blind_steps = 2
    try:
        before = probe.joints_after(from_time(probe.latest_joints().header.stamp) + DT)
        holds = sim.chunk_executor.stats.blind_holds
        actions = np.tile([0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (16, 1))
        probe.chunks.publish(chunk_msg(actions, from_time(before.header.stamp)))
        wait_for(lambda: sim.chunk_executor.stats.blind_holds > holds, what="blind hold")
        moved, drift = _moved_then_drift(probe, twin, before, settle_ticks=4)
        assert 0.02 <= moved <= 0.055, f"moved {moved:.3f} m: expected 2 ticks of 0.02 m"
        assert drift < 0.003, "arm must hold"
    finally:
        sim.chunk_executor.max_blind_steps = 0


def test_rejects_unparsable_and_malformed_chunks(graph):
    """Bytes that are no JointTrajectory and a chunk with the wrong joint names are both counted as
    rejected, logged under one cause (throttled: only the first shows), and neither stops the node."""
    sim, probe, twin = graph
    _reset(probe, "stack_blocks", 3)
    rejected = sim.chunk_executor.stats.rejected
    probe.chunks.publish_raw(b"\x00\x01\x00\x00\xff\xff\xff\x7f")  # CDR header + an absurd length
    wait_for(lambda: sim.chunk_executor.stats.rejected > rejected, what="unparsable chunk rejected")
    wait_for(lambda: any(m.name == "sim_node.rejected_chunk" and "unparsable" in m.msg
                         for m in list(probe.rosout)), what="rejected-chunk error on /rosout")
    t = from_time(probe.latest_joints().header.stamp)
    probe.chunks.publish(contract.action_chunk_msg(np.zeros((2, 7)), int(round(t * 1e9)), DT,
                                                   tuple(reversed(EE_ACTION_NAMES))))
    wait_for(lambda: sim.chunk_executor.stats.rejected > rejected + 1, what="wrong-names chunk rejected")
    after = len(probe.joints)
    wait_for(lambda: len(probe.joints) > after + 2, what="joint_states after the bad chunks")
