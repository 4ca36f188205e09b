"""The scripted expert driving the sim through a live ROS graph, natively or through the adapter.

Two ways the same end-effector chunks reach the arm, run episode by episode on loopback DDS:

- ``native``: expert_node -> /mix3d/action_chunk -> sim_node (control_mode ee_delta, the sim's own
  IK and safety layer);
- ``adapter``: expert_node -> /mix3d/action_chunk -> ee_to_joint_node (mink IK on the robot's
  description, the safety layer) -> the arm and gripper controller topics -> sim_node (control_mode joint_trajectory, the
  JointTrajectoryController stand-in).

The expert is `collect_live.ExpertNode`: an oracle that reads the sim's state and answers each
/joint_states with a one-point chunk, so the policy side is identical in both modes and what
differs is only the robot side. `mix3d_ros.graph` may use the sim (the node rooms may not).

The sim and the expert share one Python process. The adapter joins them in it by default, or runs
as its own process (`adapter_process=True`, the way it deploys: `ros2 run mix3d_ros
ee_to_joint_node`), so that it does not compete with them for one GIL.
"""
from __future__ import annotations

import subprocess
import threading
from dataclasses import asdict, dataclass

import rclpy
from rclpy.executors import MultiThreadedExecutor

from mix3d_core import contract
from mix3d_ros.graph.graph_tools import node_command, stop_processes, wait_until

MODES = ("native", "adapter")


@dataclass(frozen=True)
class DrivenEpisode:
    mode: str
    task: str
    seed: int
    success: bool
    steps: int
    chunks_sent: int


def drive_expert(mode: str, episodes: list[tuple[str, int]], *, robot_xml: str = "",
                 real_time_factor: float = 1.0, max_steps: int | None = None, image_size: int = 64,
                 episode_timeout: float = 180.0, adapter_process: bool = False) -> list[DrivenEpisode]:
    """Run the expert for each (task, seed) in `mode`; one sim_node (and adapter) for all episodes.

    `robot_xml` is the sim's robot (empty: the bundled arm) and, in adapter mode, the adapter's
    robot description too. Images are small by default: the expert does not look at them.
    `adapter_process` runs the adapter as a child process (its stderr joins this one's) instead of
    in this process; the sim's clock reaches it over DDS either way.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    from sim_bridge.config import SimConfig
    from sim_bridge.ros.sim_node import SimNode

    from mix3d_ros.graph.collect_live import ExpertNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    sim_kw = {"control_mode": "ee_delta" if mode == "native" else "joint_trajectory",
              "real_time_factor": real_time_factor, "image_size": image_size, "robot_xml": robot_xml,
              "task": episodes[0][0], "seed": episodes[0][1]}
    if max_steps:
        sim_kw["max_steps"] = max_steps
    sim = SimNode(context=ctx, **sim_kw)
    sim.stop()
    expert = ExpertNode(sim, context=ctx)
    executor = MultiThreadedExecutor(num_threads=3, context=ctx)
    executor.add_node(sim)
    executor.add_node(expert)
    adapter, adapter_exec, own_default, child = None, None, False, None
    if mode == "adapter":
        description = robot_xml or str(SimConfig().robot_xml)
        if adapter_process:
            child = subprocess.Popen(node_command("ee_to_joint_node", None, {
                "robot_description_path": description, "use_sim_time": True}), start_new_session=True)
        else:
            from mix3d_ros.nodes.ee_to_joint_node import EEToJointNode

            if not rclpy.ok():  # the Stage node lives on the default context
                rclpy.init()
                own_default = True
            adapter = EEToJointNode(["--ros-args", "-p", f"robot_description_path:={description}",
                                     "-p", "use_sim_time:=true"])
            adapter_exec = MultiThreadedExecutor(num_threads=2)
            adapter_exec.add_node(adapter.node)
    spins = [threading.Thread(target=ex.spin, daemon=True) for ex in (executor, adapter_exec) if ex]
    for t in spins:
        t.start()
    out: list[DrivenEpisode] = []
    try:
        if mode == "adapter":
            topics = (contract.ARM_CONTROLLER_TOPIC, contract.GRIPPER_CONTROLLER_TOPIC)

            def adapter_up() -> bool:
                if child is not None and child.poll() is not None:
                    raise RuntimeError(f"ee_to_joint_node exited with code {child.returncode} before it published")
                return all(sim.count_publishers(t) > 0 for t in topics)

            wait_until(adapter_up, 60.0 if child is not None else 30.0, "the adapter's publishers")
        for task, seed in episodes:
            sim.stop()
            expert.disarm()
            sim.reset_episode(task, seed)
            expert.arm()
            sent = expert.sent
            sim.start()
            wait_until(lambda: sim.episode_done, episode_timeout, f"{task} seed {seed} to end")
            sim.stop()
            out.append(DrivenEpisode(mode, task, int(seed), bool(sim.episode_success),
                                     int(sim.env.step_count), expert.sent - sent))
    finally:
        sim.stop()
        if child is not None:
            stop_processes([child])
        for ex in (executor, adapter_exec):
            if ex is not None:
                ex.shutdown(timeout_sec=5.0)
        for t in spins:  # nothing may still run on a node when it is destroyed
            t.join(timeout=5.0)
        if adapter is not None:
            adapter.node.destroy_node()
            if own_default:
                rclpy.try_shutdown()
        expert.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return out


def summary(episodes: list[DrivenEpisode]) -> dict:
    """Success counts per task and in all, plus every episode."""
    tasks: dict[str, dict] = {}
    for e in episodes:
        t = tasks.setdefault(e.task, {"successes": 0, "episodes": 0})
        t["successes"] += int(e.success)
        t["episodes"] += 1
    k = sum(int(e.success) for e in episodes)
    return {"successes": k, "episodes": len(episodes), "rate": k / len(episodes) if episodes else 0.0,
            "tasks": tasks, "runs": [asdict(e) for e in episodes]}
