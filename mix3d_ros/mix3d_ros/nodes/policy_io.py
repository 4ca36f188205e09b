"""Conversions between ROS payloads (numpy) and the policy's stage inputs/outputs (torch).

Shared by the split nodes and policy_node so both compute exactly the same thing: the same
image preprocessing, the same conditioning layout on the wire, and the same per-observation
noise (seeded from the observation stamp), which makes their chunks equal for equal inputs.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from mix3d_core.processor.actions import embodiment_postprocess
from mix3d_ros.input_guard import check_finite
from mix3d_ros.transport import from_torch, to_torch

logger = logging.getLogger(__name__)


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def preprocess(images: np.ndarray, size: int):
    """uint8 [V, H, W, 3] RGB -> float32 torch [1, V, 3, size, size] in [0, 1], by the shared
    image rule (`mix3d_core.processor.image`): views camera_node already resized to `size`
    pass through unchanged, so a frame is resized once on its way to the model."""
    from mix3d_core.processor import views_to_tensor

    return views_to_tensor(images, size).unsqueeze(0)  # [1, V, 3, H, W]


def policy_obs(policy, images: np.ndarray, view_names: list[str], instruction: str,
               joint_positions: np.ndarray) -> dict[str, Any]:
    """An observation message's arrays -> the policy's observation dict (batch of one)."""
    from mix3d_core.processor import ObservationProcessor

    proc = ObservationProcessor.for_policy(policy.config)
    views = proc.views(images, view_names)  # [1, V, 3, s, s]; checks the camera order
    return {"images": views, "instruction": [instruction], "state": proc.state(joint_positions)}  # [1, d_s]


def geometry_to_array(geo) -> tuple[np.ndarray, str]:
    return from_torch(geo)


def cond_to_arrays(cond) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Conditioning -> ({tensor name: array}, {name: dtype name}) for a TensorBundle."""
    arrays, dtypes = {}, {}

    def put(name, t):
        arrays[name], dtypes[name] = from_torch(t)

    for i, (tok, mask) in enumerate(zip(cond.tokens, cond.mask)):
        put(f"cond.{i}", tok)        # [B, L', D]
        put(f"cond_mask.{i}", mask)  # [B, L']
    if cond.extra is not None:
        put("extra", cond.extra)
    if cond.extra_mask is not None:
        put("extra_mask", cond.extra_mask)
    return arrays, dtypes


def arrays_to_cond(arrays: dict[str, np.ndarray], dtypes: dict[str, str] | None = None):
    """Inverse of `cond_to_arrays` (tensors share the received buffers)."""
    from mix3d_core.fusion import Conditioning

    dtypes = dtypes or {}
    n = sum(1 for k in arrays if k.startswith("cond."))
    if n == 0 or any(f"cond.{i}" not in arrays or f"cond_mask.{i}" not in arrays for i in range(n)):
        raise ValueError(f"conditioning bundle needs cond.0..cond.{max(n - 1, 0)} with masks, has {sorted(arrays)}")
    tt = {k: to_torch(v, dtypes.get(k)) for k, v in arrays.items()}
    return Conditioning(tokens=[tt[f"cond.{i}"] for i in range(n)],
                        mask=[tt[f"cond_mask.{i}"] for i in range(n)],
                        extra=tt.get("extra"), extra_mask=tt.get("extra_mask"))


def noise_for(policy, stamp_ns: int, seed: int):
    """Initial flow noise [1, T, d_a]: random if seed < 0, else a pure function of (seed, stamp)."""
    import torch

    c = policy.config.expert
    if seed < 0:
        return None
    gen = torch.Generator().manual_seed((int(seed) * 1_000_003 + int(stamp_ns)) % (2**63 - 1))
    return torch.randn(1, c.horizon, c.action_dim, generator=gen)  # [1, T, d_a]


def chunk_msg(policy, actions, stamp_ns: int):
    """actions [1, T, d_a] -> trajectory_msgs/JointTrajectory (docs/interfaces.md)."""
    from mix3d_core.contract import action_chunk_msg

    cfg = policy.config
    arr = actions[0].detach().float().cpu().numpy()  # [T, d_a]
    check_finite(arr)  # the robot boundary: a NaN chunk is never published, whatever made it
    emb = cfg.embodiment  # its action names, control period and gripper range
    arr = embodiment_postprocess(arr, emb)  # an absolute gripper clamped to its range (processor.actions)
    return action_chunk_msg(arr, stamp_ns, dt=emb.control_dt, names=emb.action_names)
