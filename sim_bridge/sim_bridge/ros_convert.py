"""Conversions between sim_bridge types and ROS messages (imported only by the node and its tests)."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image, JointState
from trajectory_msgs.msg import JointTrajectory

from .chunk_executor import ActionChunk
from .types import CameraModel


def _split(t: float) -> tuple[int, int]:
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def to_time(t: float) -> Time:
    sec, nanosec = _split(t)
    return Time(sec=sec, nanosec=nanosec)


def from_time(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def image_msg(img: np.ndarray, stamp: Time, frame_id: str) -> Image:
    h, w = img.shape[:2]
    msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3)
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.data = np.ascontiguousarray(img, dtype=np.uint8).tobytes()
    return msg


def image_from_msg(msg: Image) -> np.ndarray:
    if msg.encoding != "rgb8":
        raise ValueError(f"expected an rgb8 image, got encoding {msg.encoding!r}")
    return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)


def camera_info_msg(cam: CameraModel, stamp: Time, frame_id: str) -> CameraInfo:
    msg = CameraInfo(height=cam.height, width=cam.width, distortion_model="plumb_bob")
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.d = [0.0] * 5
    msg.k = cam.K.reshape(9).tolist()
    msg.r = np.eye(3).reshape(9).tolist()
    msg.p = np.hstack([cam.K, np.zeros((3, 1))]).reshape(12).tolist()
    return msg


def joint_state_msg(names: list[str], q: np.ndarray, qd: np.ndarray, stamp: Time) -> JointState:
    msg = JointState(name=list(names), position=q.tolist(), velocity=qd.tolist())
    msg.header.stamp = stamp
    return msg


def chunk_from_msg(msg: JointTrajectory, expected_names: tuple[str, ...], default_dt: float) -> ActionChunk:
    """JointTrajectory -> ActionChunk; points[i].time_from_start = i * dt (DESIGN.md section 3)."""
    if tuple(msg.joint_names) != tuple(expected_names):
        raise ValueError(f"action chunk joint_names {list(msg.joint_names)} != expected {list(expected_names)}")
    if not msg.points:
        raise ValueError("action chunk has no points")
    actions = np.array([p.positions for p in msg.points], dtype=np.float64)  # [T, 7]
    times = np.array([from_time(p.time_from_start) for p in msg.points])
    dt = float(times[1] - times[0]) if len(times) > 1 else default_dt  # one point: one control tick
    if len(times) > 1 and (dt <= 0 or not np.allclose(np.diff(times), dt, atol=1e-6)):
        raise ValueError(f"action chunk time_from_start must be i * dt with dt > 0, got {times.tolist()}")
    return ActionChunk(stamp=from_time(msg.header.stamp), dt=dt, actions=actions)


def chunk_msg(actions: np.ndarray, dt: float, stamp: float, names: tuple[str, ...]) -> JointTrajectory:
    """ActionChunk-shaped array [T, 7] -> JointTrajectory (used by tests and by policy-side code)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectoryPoint

    msg = JointTrajectory(joint_names=list(names))
    msg.header.stamp = to_time(stamp)
    for i, a in enumerate(np.asarray(actions, dtype=np.float64)):
        sec, nanosec = _split(i * dt)
        msg.points.append(JointTrajectoryPoint(positions=a.tolist(), time_from_start=Duration(sec=sec, nanosec=nanosec)))
    return msg
