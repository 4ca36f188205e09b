"""Fast message transport: rosbags CDR into raw rclpy publishes, raw subscriptions read as numpy views.

rclpy's generated Python messages convert `uint8[]` payloads element by element on some paths and
always copy them into Python objects; for multi-megabyte tensors and images that dominates a hop.
Here every message is a rosbags dataclass: publishing serialises it with rosbags' CDR (primitive
arrays are copied with one buffer copy) and hands the bytes to `Publisher.publish(bytes)`;
subscriptions are created with `raw=True` and parsed with rosbags, whose deserialiser returns
primitive arrays as `numpy.frombuffer` views of the received bytes (no copy, read-only).

The typestore is ROS 2 Jazzy plus every mix3d_msgs message, registered from the installed `.msg`
files (or the source tree of a checkout), so rosbags and rclpy agree on the wire layout.
"""
from __future__ import annotations

import functools
import importlib
import logging
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mix3d_ros.input_guard import BAD_IMAGE, Rejected, check_image

logger = logging.getLogger(__name__)

TENSOR = "mix3d_msgs/msg/Tensor"
BUNDLE = "mix3d_msgs/msg/TensorBundle"
OBSERVATION = "mix3d_msgs/msg/Observation"
IMAGE = "sensor_msgs/msg/Image"
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
STRING = "std_msgs/msg/String"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

# mix3d_msgs messages in dependency order (TensorBundle uses Tensor).
_MIX3D_MSGS = ("Tensor", "TensorBundle", "Observation", "EpisodeEvent")
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / "ros2_ws" / "src" / "mix3d_msgs" / "msg"

# numpy has no bfloat16: its bytes travel as uint16 and torch reinterprets them.
_WIRE_DTYPE = {"bfloat16": np.dtype(np.uint16)}


def _msg_dir() -> Path:
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        path = Path(prefix) / "share" / "mix3d_msgs" / "msg"
        if (path / "Tensor.msg").is_file():
            return path
    if (_SOURCE_MSG_DIR / "Tensor.msg").is_file():
        return _SOURCE_MSG_DIR
    raise FileNotFoundError("mix3d_msgs .msg files not found on AMENT_PREFIX_PATH nor in "
                            f"{_SOURCE_MSG_DIR}; source scripts/env.sh")


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Jazzy typestore with all mix3d_msgs messages (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    folder = _msg_dir()
    for name in _MIX3D_MSGS:
        store.register(get_types_from_msg((folder / f"{name}.msg").read_text(), f"mix3d_msgs/msg/{name}"))
    return store


def T(typename: str):  # noqa: N802 - reads like a type constructor at call sites
    """The rosbags message class for a ROS type name, e.g. ``T(TENSOR)(...)``."""
    return typestore().types[typename]


@functools.lru_cache(maxsize=None)
def rclpy_type(typename: str):
    """The rclpy message class (needed by rclpy to pick the type support of a topic)."""
    pkg, kind, name = typename.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def serialize(msg: Any, typename: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typename))


def deserialize(raw: bytes | memoryview, typename: str) -> Any:
    # a memoryview, because rosbags slices the buffer and slicing `bytes` would copy it
    return typestore().deserialize_cdr(memoryview(raw), typename)


# ---------------------------------------------------------------------------------------- stamps
def stamp_msg(t_ns: int):
    return T("builtin_interfaces/msg/Time")(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_msg(t_ns: int, frame_id: str = ""):
    return T("std_msgs/msg/Header")(stamp=stamp_msg(t_ns), frame_id=frame_id)


# --------------------------------------------------------------------------------------- tensors
def tensor_msg(array: np.ndarray, name: str, t_ns: int, frame_id: str = "", dtype: str | None = None):
    """numpy array -> mix3d_msgs/Tensor (C order, little-endian bytes as a uint8 view, no copy here).

    ``dtype`` overrides the recorded dtype name (``"bfloat16"`` for uint16-viewed bf16 bytes).
    """
    arr = np.asarray(array)
    if not arr.flags.c_contiguous:  # (np.ascontiguousarray would turn a 0-d array into 1-d)
        arr = arr.copy(order="C")
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    name_of_dtype = dtype or arr.dtype.name
    return T(TENSOR)(header=header_msg(t_ns, frame_id), name=name, dtype=name_of_dtype,
                     shape=np.asarray(arr.shape, dtype=np.uint32), data=arr.reshape(-1).view(np.uint8))


def tensor_array(msg: Any) -> np.ndarray:
    """mix3d_msgs/Tensor -> numpy view of its bytes with the message's dtype and shape (no copy).

    bfloat16 payloads come back as uint16 (see `to_torch`).
    """
    try:
        dtype = _WIRE_DTYPE.get(msg.dtype) or np.dtype(msg.dtype)
    except TypeError as exc:
        raise ValueError(f"tensor {msg.name!r}: unknown dtype {msg.dtype!r}") from exc
    shape = tuple(int(s) for s in msg.shape)
    data = np.asarray(msg.data, dtype=np.uint8)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if data.nbytes != expected:
        raise ValueError(f"tensor {msg.name!r}: {data.nbytes} bytes but dtype {msg.dtype} and "
                         f"shape {list(shape)} need {expected}")
    return data.view(dtype).reshape(shape)


def to_torch(array: np.ndarray, dtype_name: str | None = None):
    """numpy (possibly read-only view) -> torch tensor sharing its memory.

    Consumers only read these inputs, so sharing the read-only receive buffer is safe; torch's
    warning about non-writable arrays is silenced for that reason only.
    """
    import torch

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        t = torch.from_numpy(array)
    if dtype_name == "bfloat16":
        t = t.view(torch.bfloat16)
    return t


def from_torch(t) -> tuple[np.ndarray, str]:
    """torch tensor -> (numpy array for the wire, dtype name to record)."""
    import torch

    t = t.detach().contiguous().cpu()
    if t.dtype == torch.bfloat16:
        return t.view(torch.uint16).numpy(), "bfloat16"
    return t.numpy(), str(t.dtype).removeprefix("torch.")


def bundle_msg(tensors: Mapping[str, np.ndarray], t_ns: int, frame_id: str = "",
               dtypes: Mapping[str, str] | None = None):
    dtypes = dtypes or {}
    return T(BUNDLE)(header=header_msg(t_ns, frame_id),
                     tensors=[tensor_msg(a, n, t_ns, frame_id, dtypes.get(n)) for n, a in tensors.items()])


def bundle_arrays(msg: Any) -> dict[str, np.ndarray]:
    out = {}
    for t in msg.tensors:
        if t.name in out:
            raise ValueError(f"tensor bundle has two tensors named {t.name!r}")
        out[t.name] = tensor_array(t)
    return out


# ---------------------------------------------------------------------------------------- images
def image_msg(rgb: np.ndarray, t_ns: int, frame_id: str = ""):
    """uint8 [H, W, 3] RGB -> sensor_msgs/Image rgb8."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    h, w, _ = rgb.shape
    return T(IMAGE)(header=header_msg(t_ns, frame_id), height=h, width=w, encoding="rgb8",
                    is_bigendian=0, step=w * 3, data=rgb.reshape(-1))


_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def image_array(msg: Any, max_pixels: int = 0) -> np.ndarray:
    """sensor_msgs/Image -> uint8 [H, W, 3] RGB; rgb8 without row padding is a zero-copy view.

    Raises `input_guard.Rejected` (a ValueError) unless the header describes exactly the bytes
    (no zero size, no crop of a larger buffer) and the image has at most ``max_pixels`` pixels.
    """
    channels = _CHANNELS.get(msg.encoding)
    if channels is None:
        raise Rejected(BAD_IMAGE, f"unsupported image encoding {msg.encoding!r} (want one of "
                                  f"{sorted(_CHANNELS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.asarray(msg.data, dtype=np.uint8)
    check_image(w, h, step, channels, buf.size, max_pixels)
    img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if channels == 1:
        return np.repeat(img, 3, axis=2)
    if msg.encoding.startswith("bgr"):
        img = img[..., 2::-1]
    return img[..., :3]


def observation_msg(views: Mapping[str, np.ndarray], t_ns: int, joint_names: Sequence[str] = (),
                    joint_positions: np.ndarray | None = None, joint_stamp_ns: int | None = None,
                    frame_id: str = ""):
    """Synchronised views (policy order) + joint state -> mix3d_msgs/Observation."""
    pos = np.asarray(joint_positions if joint_positions is not None else [], dtype=np.float64)
    js = T(JOINT_STATE)(header=header_msg(t_ns if joint_stamp_ns is None else joint_stamp_ns),
                        name=list(joint_names), position=pos, velocity=np.zeros(0), effort=np.zeros(0))
    return T(OBSERVATION)(header=header_msg(t_ns, frame_id), view_names=list(views),
                          images=[image_msg(v, t_ns, f"{n}_optical_frame") for n, v in views.items()],
                          joint_state=js)


def observation_arrays(msg: Any, max_pixels: int = 0) -> tuple[np.ndarray, list[str], np.ndarray]:
    """mix3d_msgs/Observation -> (images uint8 [V, H, W, 3], view names, joint positions float64)."""
    if len(msg.view_names) != len(msg.images) or not msg.images:
        raise ValueError(f"observation has {len(msg.view_names)} view names and {len(msg.images)} images")
    imgs = [image_array(i, max_pixels) for i in msg.images]
    if len({i.shape for i in imgs}) != 1:
        raise ValueError(f"observation views differ in size: {[i.shape for i in imgs]}")
    return np.stack(imgs), list(msg.view_names), np.asarray(msg.joint_state.position, dtype=np.float64)


# -------------------------------------------------------------------------------- rclpy plumbing
class RawPublisher:
    """An rclpy publisher fed rosbags messages, serialised once with CDR and published raw."""

    def __init__(self, node, typename: str, topic: str, qos):
        self.typename = typename
        self.pub = node.create_publisher(rclpy_type(typename), topic, qos)

    def publish(self, msg: Any) -> int:
        raw = serialize(msg, self.typename)
        self.pub.publish(raw)
        return len(raw)

    def publish_raw(self, raw: bytes) -> None:
        self.pub.publish(raw)

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def destroy(self) -> None:
        self.pub.destroy()


def raw_subscription(node, typename: str, topic: str, callback: Callable[[Any], None], qos,
                     on_error: Callable[[Exception, bytes], None] | None = None, **kwargs):
    """Subscribe with ``raw=True``; ``callback`` gets the rosbags message (arrays are views).

    A message that does not parse goes to ``on_error`` (default: log) and never raises into the
    executor, so one bad message cannot stop a node.
    """
    def _on_raw(raw: bytes) -> None:
        try:
            msg = deserialize(raw, typename)
        except Exception as exc:  # noqa: BLE001 - any parse failure is one dropped message
            if on_error is not None:
                on_error(exc, raw)
            else:
                logger.error("dropping unparsable %s on %s: %s", typename, topic, exc)
            return
        callback(msg)

    return node.create_subscription(rclpy_type(typename), topic, _on_raw, qos, raw=True, **kwargs)


# QoS of the robot boundary (DESIGN.md section 3) and of the internal tensor topics.
def qos_sensor():
    from rclpy.qos import qos_profile_sensor_data
    return qos_profile_sensor_data


def qos_sensor_latest():
    """Sensor-data QoS with depth 1, for a stage that should always work on the newest input."""
    from rclpy.qos import QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
    return QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1,
                      reliability=QoSReliabilityPolicy.BEST_EFFORT)


def qos_reliable(depth: int = 1, latched: bool = False):
    from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
    return QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=QoSReliabilityPolicy.RELIABLE,
                      durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if latched else QoSDurabilityPolicy.VOLATILE)
