"""What the sim_node tests share: a SimNode and a probe node on one rclpy context, spun in a thread.

The probe commands as the policy side does (the contract codec's messages as raw CDR, the
contract's QoS) and listens with plain rclpy subscriptions, so the sim's messages are checked as
any ROS subscriber reads them. (Not a test module: imported by the test_sim_*.py files.)
"""
from __future__ import annotations

import json
import threading
import time
from contextlib import contextmanager

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from mix3d_msgs.msg import EpisodeEvent
from mix3d_msgs.srv import GetEpisodeStatus, ResetEpisode
from rcl_interfaces.msg import Log
from rclpy.executors import MultiThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from mix3d_core import contract
from mix3d_ros.nodes.diagnostics import status_values
from mix3d_ros.qos_bridge import topic_qos
from mix3d_ros.transport import RawPublisher

DT = 0.2


def from_time(stamp) -> float:
    return contract.stamp_ns(stamp) / 1e9


def wait_for(pred, timeout: float = 20.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Probe:
    """The other side of the robot boundary: a separate node that listens and commands over DDS."""

    def __init__(self, node) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.images: list[Image] = []
        self.joints: list[JointState] = []
        self.events: list[EpisodeEvent] = []
        self.rosout: list[Log] = []
        self.executed: list[JointTrajectory] = []
        self.stats_msgs: list[String] = []
        self.diagnostics: list[DiagnosticArray] = []
        node.create_subscription(Image, "/camera/primary/image_raw", self._add(self.images), qos_profile_sensor_data)
        node.create_subscription(JointState, "/joint_states", self._add(self.joints), qos_profile_sensor_data)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(EpisodeEvent, "/mix3d/episode", self._add(self.events), latched)
        node.create_subscription(Log, "/rosout", self._add(self.rosout), latched)
        node.create_subscription(JointTrajectory, contract.EXECUTED_ACTION_TOPIC, self._add(self.executed),
                                 topic_qos(contract.EXECUTED_ACTION_TOPIC))
        node.create_subscription(String, contract.SIM_STATS_TOPIC, self._add(self.stats_msgs),
                                 topic_qos(contract.SIM_STATS_TOPIC))
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._add(self.diagnostics),
                                 topic_qos(contract.DIAGNOSTICS_TOPIC))
        self.chunks = RawPublisher(node, contract.TRAJECTORY, contract.ACTION_TOPIC, topic_qos(contract.ACTION_TOPIC))
        self.arm = RawPublisher(node, contract.TRAJECTORY, contract.ARM_CONTROLLER_TOPIC,
                                topic_qos(contract.ARM_CONTROLLER_TOPIC))
        self.gripper = RawPublisher(node, contract.TRAJECTORY, contract.GRIPPER_CONTROLLER_TOPIC,
                                    topic_qos(contract.GRIPPER_CONTROLLER_TOPIC))
        self.estop_pub = node.create_publisher(Bool, contract.ESTOP_TOPIC, topic_qos(contract.ESTOP_TOPIC))
        self.reset_cli = node.create_client(ResetEpisode, contract.SIM_RESET_SERVICE)
        self.status_cli = node.create_client(GetEpisodeStatus, contract.SIM_STATUS_SERVICE)
        self.estop_cli = node.create_client(Trigger, "/sim_node/estop")
        self.release_cli = node.create_client(Trigger, "/sim_node/estop_release")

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

    def joints_after(self, t: float, timeout: float = 20.0) -> JointState:
        """The first joint state stamped at or after sim time `t` (waits for it)."""
        return wait_for(lambda: next((m for m in list(self.joints) if from_time(m.header.stamp) >= t - 1e-9), None),
                        timeout, what=f"joint_states after {t}")

    def joints_between(self, t0: float, t1: float) -> list[JointState]:
        with self.lock:
            return [m for m in self.joints if t0 - 1e-9 <= from_time(m.header.stamp) <= t1 + 1e-9]

    def now(self) -> float:
        """Sim time of the newest joint state."""
        return from_time(self.latest_joints().header.stamp)

    def stats(self) -> dict:
        with self.lock:
            return json.loads(self.stats_msgs[-1].data) if self.stats_msgs else {}

    def diag(self) -> dict[str, str]:
        """The key/values of the newest sim_node status on /diagnostics ({} before the first)."""
        with self.lock:
            for msg in reversed(self.diagnostics):
                found = status_values(msg, "sim_node")
                if found is not None:
                    level, message, values = found
                    return {**values, "_level": level, "_message": message}
        return {}

    def wait_counted(self, key: str, before: int, what: str) -> None:
        """Counter `key` above `before` on ~/stats and on /diagnostics."""
        wait_for(lambda: self.stats().get(key, 0) > before, what=f"{what}: {key} on ~/stats")
        wait_for(lambda: int(self.diag().get(key, 0)) > before, what=f"{what}: {key} on /diagnostics")

    def reset(self, task: str, seed: int) -> float:
        """Reset the sim; the sim time of the new episode's START."""
        res = self.call(self.reset_cli, ResetEpisode.Request(task=task, seed=seed))
        assert res.success, res.message
        start = wait_for(lambda: next((e for e in list(self.events) if e.episode_id == res.episode_id
                                       and e.event == EpisodeEvent.START), None), what="START event")
        return from_time(start.header.stamp)


def chunk_msg(actions: np.ndarray, t_obs: float, names=contract.EE_ACTION_NAMES):
    """[T, 7] actions at spacing DT, stamped with the observation at `t_obs` s."""
    return contract.action_chunk_msg(np.asarray(actions, dtype=np.float64), int(round(t_obs * 1e9)), DT, names)


def trajectory_msg(names, times, positions, stamp: float = 0.0):
    """A controller's JointTrajectory: point i at time_from_start times[i] (s), header.stamp `stamp` s."""
    msg = contract.action_chunk_msg(np.ascontiguousarray(positions, dtype=np.float64), int(round(stamp * 1e9)),
                                    DT, list(names))
    for point, t in zip(msg.points, times):
        point.time_from_start = contract.duration(t)
    return msg


def drive(probe: Probe, action, ticks: int, stop: threading.Event | None = None) -> list[float]:
    """Answer each of the next `ticks` observations with a chunk, as a policy replanning every
    period does: `action(k)` is the k-th chunk's [T, 7] (or [7]); returns the stamps answered."""
    stamps: list[float] = []
    t = probe.now()
    for k in range(ticks):
        if stop is not None and stop.is_set():
            break
        t = from_time(probe.joints_after(t + DT / 2).header.stamp)
        probe.chunks.publish(chunk_msg(np.atleast_2d(action(k)), t))
        stamps.append(t)
    return stamps


@contextmanager
def sim_graph(**sim_kw):
    """A started SimNode(**sim_kw) and a Probe, on their own context; yields (sim, probe)."""
    from sim_bridge.ros.sim_node import SimNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    sim = SimNode(context=ctx, **sim_kw)
    probe_node = rclpy.create_node("sim_probe", context=ctx)
    probe = Probe(probe_node)
    executor = MultiThreadedExecutor(num_threads=3, context=ctx)
    executor.add_node(sim)
    executor.add_node(probe_node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    sim.start()
    try:
        wait_for(lambda: len(probe.joints) > 3, what="first joint_states")
        yield sim, probe
    finally:
        executor.shutdown()
        sim.destroy_node()
        probe_node.destroy_node()
        rclpy.shutdown(context=ctx)
