"""sim_node's joint_trajectory mode: the sim behind two ros2_control-like JointTrajectoryControllers.

The arm controller takes trajectory_msgs/JointTrajectory on `arm_controller_topic` naming the six
arm joints, the gripper controller on `gripper_controller_topic` naming the finger joints the
gripper actuators drive (left_finger on both robot models: right_finger follows it by an
equality), in joint units (radians; metres for the fingers). Each is a `JointTrajectoryFollower`
(its docstring has the semantics: replace, start stamp, linear interpolation, hold, rejections).
Every physics step of a control period gets the followers' positions at its end time, so the
actuators see a trajectory sampled at the physics rate, as a JTC's update loop does at its rate.

There are no action chunks and no safety layer here: a real ros2_control arm does not run ours,
so neither does its stand-in; the node in front of it (ee_to_joint_node) enforces it.
/mix3d/executed_action reports each tick in the joint_pos action names: the six commanded arm
joints at the end of the tick and the commanded gripper in [0, 1] from the finger target
(`frame_id` "hold" once both trajectories have reached their last point).
"""
from __future__ import annotations

from functools import partial

import numpy as np

from mix3d_core import contract

from ..joint_trajectory import JointTrajectoryFollower, TrajectoryRejected
from .wire import trajectory_fields


class TrajectoryMode:
    def __init__(self, node, p: dict) -> None:
        if node.lockstep:
            raise ValueError("SimNode: lockstep waits for action chunks, which control_mode joint_trajectory "
                             "does not take; run it with lockstep false")
        self.node = node
        self.names = contract.JOINT_ACTION_NAMES
        self.topics = {"arm": str(p["arm_controller_topic"]), "gripper": str(p["gripper_controller_topic"])}
        self.followers: dict[str, JointTrajectoryFollower] = {}  # made at the first reset (the model's fingers)
        self.unparsable = {name: 0 for name in self.topics}
        self.ticks = {"ticks_executed": 0, "ticks_held": 0}
        for name, topic in self.topics.items():
            node.wire.subscribe(topic, partial(self.on_trajectory, name), partial(self.on_bad, name))

    def reset(self) -> None:
        """Hold the env's commanded pose (an episode reset puts the arm home, the gripper open)."""
        ctl = self.node.env.controller
        start = {"arm": ctl.q_cmd, "gripper": ctl.gripper_ctrl(ctl.gripper_cmd)}
        if not self.followers:
            joints = {"arm": contract.ARM_JOINT_NAMES, "gripper": self.node.env.gripper_joint_names}
            self.followers = {n: JointTrajectoryFollower(joints[n], start[n]) for n in self.topics}
        for name, follower in self.followers.items():
            follower.reset(start[name])

    def counters(self) -> dict:
        out = dict(self.ticks)
        for name, follower in self.followers.items():
            out.update({f"{name}_{k}": int(v) for k, v in follower.counts.items()})
            out[f"{name}_rejected_unparsable"] = self.unparsable[name]
        return out

    def tick(self, now: float):
        """(executed action [7], held, StepResult) of the control period starting at `now`."""
        env = self.node.env
        times = now + (np.arange(env.cfg.substeps) + 1) * env.cfg.physics_dt  # end of each physics step
        result = env.follow(self.followers["arm"].sample(times), self.followers["gripper"].sample(times))
        held = now >= max(f.end_time for f in self.followers.values())
        self.ticks["ticks_held" if held else "ticks_executed"] += 1
        return np.r_[env.controller.q_cmd, env.controller.gripper_cmd], held, result

    def on_trajectory(self, name: str, msg) -> None:
        node = self.node
        node.health.received(self.topics[name])
        with node._lock:
            follower = self.followers.get(name)
            if follower is None:  # before the first reset (the constructor waits for it): cannot happen
                return
            names, stamp, times, positions = trajectory_fields(msg)
            try:
                follower.set_trajectory(names, times, positions, stamp or None, node.sim_time)
            except TrajectoryRejected as err:
                node._warn(f"rejected_{name}_trajectory", f"rejected {name} trajectory on {self.topics[name]} "
                           f"({err.cause}): {err}", error=True)
            # ~/stats follows at the end of this control period (SimNode.tick): not per message

    def on_bad(self, name: str, err: Exception, _raw: bytes) -> None:
        with self.node._lock:
            self.unparsable[name] += 1
            self.node._warn(f"rejected_{name}_trajectory", f"rejected unparsable {name} trajectory on "
                            f"{self.topics[name]}: {err}", error=True)
