"""sim_node's ROS parameters: name -> (default, description), declared with these descriptions.

A table of its own so that tests, benchmarks and docs read the defaults without starting a node.
"""
from __future__ import annotations

SIM_PARAMS = {
    "task": ("carrot_on_plate", "task id loaded at start"),
    "seed": (0, "placement seed of the first episode"),
    "real_time_factor": (1.0, "sim seconds per wall second; <= 0 runs as fast as possible"),
    "image_size": (224, "camera image width and height in pixels"),
    "control_mode": ("ee_delta", "ee_delta (7-D BridgeV2 deltas) or joint_pos (6 joints + gripper)"),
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
    "max_blind_steps": (2, "hold when the current chunk has been executed this many control periods without "
                           "a newer one (the policy replans every period; 0 = execute chunks to their end). "
                           "Lockstep ignores it: it executes execute_steps of each chunk by design"),
}
