"""sim_node's ROS parameters: name -> (default, description), declared with these descriptions.

A table of its own so that tests, benchmarks and docs read the defaults without starting a node.
`NODE_PARAMS` adds the safety layer's own table (`mix3d_core.robot.safety.SAFETY_PARAMS`, shared
with every node that enforces it): sim_node declares both.
"""
from __future__ import annotations

from mix3d_core import contract
from mix3d_core.robot.safety import SAFETY_PARAMS

CONTROL_MODES = ("ee_delta", "joint_pos", "joint_trajectory")

SIM_PARAMS = {
    "task": ("carrot_on_plate", "task id loaded at start"),
    "seed": (0, "placement seed of the first episode"),
    "real_time_factor": (1.0, "sim seconds per wall second; <= 0 runs as fast as possible"),
    "image_size": (224, "camera image width and height in pixels"),
    "control_mode": ("ee_delta", "ee_delta (7-D BridgeV2 delta chunks), joint_pos (chunks of 6 joints + gripper) "
                                 "or joint_trajectory (a ros2_control JointTrajectoryController: joint-space "
                                 "JointTrajectory on arm_controller_topic and gripper_controller_topic, no "
                                 "action chunks, no safety layer: the adapter in front enforces it)"),
    "arm_controller_topic": (contract.ARM_CONTROLLER_TOPIC, "joint_trajectory: the arm's JointTrajectory topic "
                                                            "(the 6 arm joints, any order)"),
    "gripper_controller_topic": (contract.GRIPPER_CONTROLLER_TOPIC,
                                 "joint_trajectory: the gripper's JointTrajectory topic: the finger joints the "
                                 "gripper actuators drive (left_finger on the bundled and Menagerie models; "
                                 "right_finger follows by an equality), positions in metres (0.015 closed .. "
                                 "0.037 open)"),
    "diagnostics_period": (1.0, "seconds between sim_node's /diagnostics messages"),
    "stale_threshold": (1.0, "drop chunks stamped this many seconds before the newest observation"),
    "watchdog_timeout": (2.0, "stop the current chunk and hold position when no new chunk arrived for "
                               "this many sim seconds"),
    "max_steps": (60, "control steps per episode"),
    "robot_xml": ("", "MJCF of another robot with wx250s joint names; empty = bundled wx250s_like"),
    "lockstep": (False, "step only while executing a chunk; wait (clock stopped) for a chunk stamped with "
                        "the newest observation after each reset and each executed chunk; nothing is "
                        "published before the first ~/reset"),
    "execute_steps": (0, "lockstep: control steps of each chunk executed before waiting for the next "
                         "(open-loop k); 0 = the whole chunk"),
    "resend_period": (1.0, "lockstep: re-publish the waiting observation every this many wall seconds"),
    "auto_reset": (False, "after an episode ends, start the next (same task, next seed) auto_reset_delay sim "
                          "seconds later, so a graph without a task runner (mix3d up) keeps working; off for "
                          "evaluation, where the task runner resets (and lockstep refuses it)"),
    "auto_reset_delay": (2.0, "auto_reset: sim seconds the arm holds between the end of an episode and the next"),
    "max_blind_steps": (2, "hold when the current chunk has been executed this many control periods without "
                           "a newer one (the policy replans every period; 0 = execute chunks to their end). "
                           "Lockstep ignores it: it executes execute_steps of each chunk by design"),
}

if set(SIM_PARAMS) & set(SAFETY_PARAMS):  # one name, two meanings: a node could not declare both
    raise RuntimeError(f"sim_node parameters clash with SAFETY_PARAMS: {sorted(set(SIM_PARAMS) & set(SAFETY_PARAMS))}")
NODE_PARAMS = {**SIM_PARAMS, **SAFETY_PARAMS}


def check_params(p: dict) -> None:
    """The rules across sim_node's parameters (ValueError naming them: the node exits 2)."""
    if p["control_mode"] not in CONTROL_MODES:
        raise ValueError(f"SimNode: control_mode must be one of {CONTROL_MODES}, got {p['control_mode']!r}")
    if int(p["execute_steps"]) < 0 or float(p["resend_period"]) <= 0:
        raise ValueError(f"SimNode: execute_steps must be >= 0 and resend_period > 0, got "
                         f"{p['execute_steps']} and {p['resend_period']}")
    if (p["auto_reset"] and p["lockstep"]) or float(p["auto_reset_delay"]) < 0:
        raise ValueError(f"SimNode: auto_reset (starts episodes itself) excludes lockstep (waits for a task "
                         f"runner's ~/reset), and auto_reset_delay must be >= 0, got {p['auto_reset_delay']}")
