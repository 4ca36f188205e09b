"""Robot-boundary ROS messages (rosbags typestore classes, never rclpy) to and from numpy.

Topic names and types follow DESIGN.md section 3; the env observation / 7-D action contract
follows docs/interfaces.md.  These helpers are shared by the in-process collector, the recorder
and the dataset reader, so a bag written by any of them reads the same.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from mix3d_core.data.typestore import EPISODE_EVENT, mix3d_typestore

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"

JOINT_STATES_TOPIC = "/joint_states"
ACTION_TOPIC = "/mix3d/action_chunk"
# what the robot side executed each control tick: a one-point JointTrajectory stamped with the
# observation it followed (docs/interfaces.md); frame_id HOLD_FRAME marks a tick held for lack of a chunk
EXECUTED_ACTION_TOPIC = "/mix3d/executed_action"
HOLD_FRAME = "hold"
INSTRUCTION_TOPIC = "/mix3d/instruction"
EPISODE_TOPIC = "/mix3d/episode"
CLOCK_TOPIC = "/clock"
DEFAULT_CAMERAS = ("primary", "wrist")
ACTION_NAMES = ("ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw", "gripper")
CONTROL_DT = 0.2  # 5 Hz control

EVENT_START, EVENT_END, EVENT_STEP = 0, 1, 2


def image_topic(camera: str) -> str:
    return f"/camera/{camera}/image_raw"


def camera_info_topic(camera: str) -> str:
    return f"/camera/{camera}/camera_info"


def _t():
    return mix3d_typestore().types


def stamp(t_ns: int):
    return _t()["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def stamp_ns(msg_stamp) -> int:
    return int(msg_stamp.sec) * 1_000_000_000 + int(msg_stamp.nanosec)


def header(t_ns: int, frame_id: str = ""):
    return _t()["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=frame_id)


def duration(seconds: float):
    ns = int(round(seconds * 1e9))
    return _t()["builtin_interfaces/msg/Duration"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_msg(rgb: np.ndarray, t_ns: int, frame_id: str = ""):
    """uint8 [H, W, 3] RGB -> sensor_msgs/Image rgb8."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    h, w, _ = rgb.shape
    return _t()[IMAGE](header=header(t_ns, frame_id), height=h, width=w, encoding="rgb8",
                       is_bigendian=0, step=w * 3, data=rgb.reshape(-1))


def image_to_rgb(msg) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) -> uint8 [H, W, 3] RGB."""
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(msg.encoding)
    if channels is None:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    buf = np.frombuffer(np.asarray(msg.data, dtype=np.uint8), dtype=np.uint8)
    rows = buf[: msg.height * msg.step].reshape(msg.height, msg.step)
    img = rows[:, : msg.width * channels].reshape(msg.height, msg.width, channels)
    if msg.encoding == "mono8":
        return np.repeat(img, 3, axis=2)
    if msg.encoding.startswith("bgr"):
        img = img[..., 2::-1]
    return np.ascontiguousarray(img[..., :3])


def camera_info_msg(K: np.ndarray, width: int, height: int, t_ns: int, frame_id: str = ""):
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = np.zeros((3, 4))  # [3, 4]
    P[:, :3] = K
    return _t()[CAMERA_INFO](
        header=header(t_ns, frame_id), height=int(height), width=int(width),
        distortion_model="plumb_bob", d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1),
        p=P.reshape(-1), binning_x=0, binning_y=0,
        roi=_t()["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                     do_rectify=False),
    )


def joint_state_msg(names: Sequence[str], positions, velocities, t_ns: int, efforts=None):
    pos = np.asarray(positions, dtype=np.float64)
    vel = np.asarray(velocities if velocities is not None else [], dtype=np.float64)
    eff = np.asarray(efforts if efforts is not None else [], dtype=np.float64)
    return _t()[JOINT_STATE](header=header(t_ns), name=list(names), position=pos, velocity=vel,
                             effort=eff)


def action_chunk_msg(actions: np.ndarray, t_obs_ns: int, dt: float = CONTROL_DT,
                     names: Sequence[str] = ACTION_NAMES):
    """[T, d_a] actions -> JointTrajectory stamped with the source observation's stamp."""
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim == 1:
        actions = actions[None]  # [1, d_a]
    if actions.shape[1] != len(names):
        raise ValueError(f"action dim {actions.shape[1]} != {len(names)} joint names")
    point = _t()["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0)
    points = [point(positions=a, velocities=empty, accelerations=empty, effort=empty,
                    time_from_start=duration(i * dt)) for i, a in enumerate(actions)]
    return _t()[TRAJECTORY](header=header(t_obs_ns), joint_names=list(names), points=points)


def executed_action_msg(action: np.ndarray, t_obs_ns: int, *, hold: bool = False,
                        dt: float = CONTROL_DT, names: Sequence[str] = ACTION_NAMES):
    """One executed action [d_a] -> the one-point JointTrajectory of ``EXECUTED_ACTION_TOPIC``."""
    msg = action_chunk_msg(np.asarray(action, dtype=np.float64).reshape(1, -1), t_obs_ns, dt, names)
    msg.header.frame_id = HOLD_FRAME if hold else ""
    return msg


def action_chunk_to_array(msg) -> np.ndarray:
    """JointTrajectory -> [T, d_a] float64."""
    if not msg.points:
        return np.zeros((0, len(msg.joint_names)))
    return np.stack([np.asarray(p.positions, dtype=np.float64) for p in msg.points])


def string_msg(text: str):
    return _t()[STRING](data=text)


def clock_msg(t_ns: int):
    return _t()[CLOCK](clock=stamp(t_ns))


def episode_event_msg(event: int, t_ns: int, *, episode_id: str, task: str = "",
                      instruction: str = "", seed: int = 0, success: bool = False, steps: int = 0):
    return _t()[EPISODE_EVENT](header=header(t_ns), episode_id=episode_id, task=task,
                               instruction=instruction, seed=int(seed), event=int(event),
                               success=bool(success), steps=int(steps))


def observation_messages(obs: Any, t_ns: int | None = None,
                         with_camera_info: bool = True) -> Iterator[tuple[str, str, Any]]:
    """An env ``Observation`` (docs/interfaces.md) -> (topic, msgtype, msg) for every boundary topic.

    Duck-typed on the Observation fields so this module never imports sim_bridge.
    """
    t_ns = int(round(obs.time * 1e9)) if t_ns is None else int(t_ns)
    for name, rgb in obs.images.items():
        yield image_topic(name), IMAGE, image_msg(rgb, t_ns, frame_id=f"{name}_optical_frame")
        cams = getattr(obs, "cameras", None) or {}
        if with_camera_info and name in cams:
            cam = cams[name]
            yield (camera_info_topic(name), CAMERA_INFO,
                   camera_info_msg(cam.K, cam.width, cam.height, t_ns, f"{name}_optical_frame"))
    yield (JOINT_STATES_TOPIC, JOINT_STATE,
           joint_state_msg(obs.joint_names, obs.joint_positions, obs.joint_velocities, t_ns))
