"""Names at the robot boundary: topics, message types, cameras, actions, joints, control period.

The one place these strings are spelled (docs/interfaces.md describes the contract; a test scans
the packages for copies). A real robot, the sim and the policy graph all speak these names.
Nothing here imports ROS: mix3d_core, mix3d_ros and sim_bridge may all import this module.
"""
from __future__ import annotations

from types import ModuleType

from mix3d_core.contract.embodiment import GRIPPER as _GRIPPER
from mix3d_core.contract.robots import WIDOWX, WIDOWX_JOINT

# --------------------------------------------------------------------------------- message types
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TRAJECTORY_POINT = "trajectory_msgs/msg/JointTrajectoryPoint"
STRING = "std_msgs/msg/String"
BOOL = "std_msgs/msg/Bool"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"
DURATION = "builtin_interfaces/msg/Duration"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
# our own messages (ros2_ws/src/mix3d_msgs/msg), in dependency order: TensorBundle uses Tensor
TENSOR = "mix3d_msgs/msg/Tensor"
BUNDLE = "mix3d_msgs/msg/TensorBundle"
OBSERVATION = "mix3d_msgs/msg/Observation"
EPISODE_EVENT = "mix3d_msgs/msg/EpisodeEvent"
SHM_REF = "mix3d_msgs/msg/ShmRef"  # where a same-host message lies in shared memory
MIX3D_MSGS = (TENSOR, BUNDLE, OBSERVATION, EPISODE_EVENT, SHM_REF)

# EpisodeEvent.event values (the constants of EpisodeEvent.msg)
EVENT_START, EVENT_END, EVENT_STEP = 0, 1, 2

# ------------------------------------------------------------------ robot boundary (robot side)
JOINT_STATES_TOPIC = "/joint_states"
ACTION_TOPIC = "/mix3d/action_chunk"
# what the robot side executed each control tick: a one-point JointTrajectory stamped with the
# observation it followed (docs/interfaces.md); frame_id HOLD_FRAME marks a tick held for lack of a chunk
EXECUTED_ACTION_TOPIC = "/mix3d/executed_action"
HOLD_FRAME = "hold"
INSTRUCTION_TOPIC = "/mix3d/instruction"
EPISODE_TOPIC = "/mix3d/episode"
CLOCK_TOPIC = "/clock"
CAMERA_PREFIX = "/camera/"
IMAGE_SUFFIX = "/image_raw"
CAMERA_INFO_SUFFIX = "/camera_info"
# the emergency stop: latched std_msgs/Bool, True = stop, False = released; every node that
# enforces the safety layer (mix3d_core.robot.safety) listens, and its ~/estop services publish here
ESTOP_TOPIC = "/mix3d/estop"
# the robot announces what it is: latched std_msgs/String, `Embodiment.to_json()` (a driver's node
# publishes it; a policy node for another embodiment refuses to run, in one line naming both)
EMBODIMENT_TOPIC = "/mix3d/embodiment"
# ros2_control's JointTrajectoryController listens on /<controller>/joint_trajectory
ARM_CONTROLLER_TOPIC = "/arm_controller/joint_trajectory"
GRIPPER_CONTROLLER_TOPIC = "/gripper_controller/joint_trajectory"

# --------------------------------------------------------------- policy graph (internal topics)
OBSERVATION_TOPIC = "/mix3d/observation"  # camera_node -> stages: synchronised views + joints
GEOMETRY_TOPIC = "/mix3d/geometry"  # geometry_node -> policy stage: VGGT tokens
CONDITIONING_TOPIC = "/mix3d/conditioning"  # encoder_node -> action stage: fused MLLM tokens
DIAGNOSTICS_TOPIC = "/diagnostics"
PLUMBING_TENSOR_TOPIC = "/mix3d/plumbing/tensor"  # the transport self-test (mix3d_ros.graph.plumbing)
PLUMBING_IMAGE_TOPIC = "/mix3d/plumbing/image"

# ------------------------------------------------------------------------------ the sim as robot
SIM_NODE = "sim_node"
SIM_RESET_SERVICE = f"/{SIM_NODE}/reset"
SIM_STATUS_SERVICE = f"/{SIM_NODE}/status"
SIM_STATS_TOPIC = f"/{SIM_NODE}/stats"  # latched ChunkExecutor counters (JSON)

# ------------------------------------------------------------------------- cameras, joints, actions
# The default robot's names, all derived from its embodiment (contract.embodiment.WIDOWX, the sim's
# WidowX-250s-like arm of sim_bridge/assets/wx250s_like.xml): another robot brings its own spec.
DEFAULT_CAMERAS: tuple[str, ...] = WIDOWX.camera_names  # policy camera order; the first is VGGT's reference
JOINT_NAMES: tuple[str, ...] = WIDOWX.joint_names
ARM_JOINT_NAMES: tuple[str, ...] = WIDOWX.arm_joint_names
FINGER_JOINT_NAMES: tuple[str, ...] = WIDOWX.gripper_joints
GRIPPER = _GRIPPER
# JointTrajectory joint_names of the default 7-D end-effector action (BridgeV2 deltas + gripper)
EE_ACTION_NAMES: tuple[str, ...] = WIDOWX.action_names
ACTION_NAMES = EE_ACTION_NAMES
# joint-position control: the arm joints + gripper
JOINT_ACTION_NAMES: tuple[str, ...] = WIDOWX_JOINT.action_names
CONTROL_DT = WIDOWX.control_dt  # seconds per control step (5 Hz); chunk point i is at time_from_start i * dt


def image_topic(camera: str) -> str:
    return f"{CAMERA_PREFIX}{camera}{IMAGE_SUFFIX}"


def camera_of_topic(topic: str) -> str | None:
    """The camera name of an image topic (`/camera/<name>/image_raw`), else None."""
    if topic.startswith(CAMERA_PREFIX) and topic.endswith(IMAGE_SUFFIX):
        name = topic[len(CAMERA_PREFIX): -len(IMAGE_SUFFIX)]
        return name if name and "/" not in name else None
    return None


def cameras_of_topics(topics) -> list[str]:
    """Camera names among `topics`, `primary` first (the policy's reference view), the rest sorted."""
    names = sorted({c for t in topics if (c := camera_of_topic(t))})
    return sorted(names, key=lambda n: n != DEFAULT_CAMERAS[0])


def camera_info_topic(camera: str) -> str:
    return f"{CAMERA_PREFIX}{camera}{CAMERA_INFO_SUFFIX}"


def is_image_topic(topic: str) -> bool:
    return topic.startswith(CAMERA_PREFIX) and topic.endswith(IMAGE_SUFFIX)


def camera_of(topic: str) -> str:
    """``/camera/<name>/image_raw`` or ``.../camera_info`` -> ``<name>``."""
    if not topic.startswith(CAMERA_PREFIX):
        raise ValueError(f"{topic!r} is not a camera topic ({CAMERA_PREFIX}<name>/...)")
    return topic[len(CAMERA_PREFIX):].split("/", 1)[0]


def action_names(control_mode: str) -> tuple[str, ...]:
    """JointTrajectory joint_names of the default robot's control mode (``ee_delta`` or ``joint_pos``)."""
    names = {"ee_delta": EE_ACTION_NAMES, "joint_pos": JOINT_ACTION_NAMES}.get(control_mode)
    if names is None:
        raise ValueError(f"unknown control mode {control_mode!r}; known: ee_delta, joint_pos")
    return names


def boundary_topics(cameras: list[str] | tuple[str, ...] = DEFAULT_CAMERAS) -> dict[str, str]:
    """topic -> message type of every robot-boundary topic (what a recorder records)."""
    topics = {}
    for name in cameras:
        topics[image_topic(name)] = IMAGE
        topics[camera_info_topic(name)] = CAMERA_INFO
    topics.update({JOINT_STATES_TOPIC: JOINT_STATE, ACTION_TOPIC: TRAJECTORY,
                   EXECUTED_ACTION_TOPIC: TRAJECTORY, INSTRUCTION_TOPIC: STRING,
                   CLOCK_TOPIC: CLOCK, EPISODE_TOPIC: EPISODE_EVENT})
    return topics



# what ``from mix3d_core import contract`` re-exports: this module's own public names
__all__ = [n for n, v in list(globals().items()) if not n.startswith("_")
           and getattr(v, "__module__", __name__) == __name__ and not isinstance(v, ModuleType)]
