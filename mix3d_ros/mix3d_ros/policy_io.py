"""Conversions between ROS payloads (numpy) and the policy's stage inputs/outputs (torch).

Shared by the split nodes and policy_node so both compute exactly the same thing: the same
image preprocessing, the same conditioning layout on the wire, and the same per-observation
noise (seeded from the observation stamp), which makes their chunks equal for equal inputs.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mix3d_ros.input_guard import check_finite
from mix3d_ros.transport import from_torch, to_torch

logger = logging.getLogger(__name__)

STAGES = ("geometry", "encoder", "action", "all")
# submodules each stage needs; the rest is freed after loading (matters at the full preset)
_KEEP = {"geometry": {"vggt", "fusion"}, "encoder": {"mllm", "fusion"}, "action": {"expert"},
         "all": {"vggt", "mllm", "fusion", "expert"}}


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def load_stage_policy(checkpoint: str, stage: str, device: str = "cpu", threads: int = 0):
    """VLAPolicy from a checkpoint directory in eval mode, keeping only what ``stage`` runs."""
    import torch

    from mix3d_core.policy import VLAPolicy

    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    if not Path(checkpoint).is_dir():
        raise FileNotFoundError(f"checkpoint directory '{checkpoint}' does not exist")
    if threads > 0:
        torch.set_num_threads(threads)
        try:  # inter-op pool too: it only matters for parallel graph ops, and each thread costs a core
            torch.set_num_interop_threads(threads)
        except RuntimeError:  # already set (a second stage in this process)
            pass
    policy = VLAPolicy.from_pretrained(checkpoint, map_location=device).eval()
    for name in ("vggt", "mllm", "fusion", "expert"):
        if name not in _KEEP[stage]:
            setattr(policy, name, None)
    return policy


def preprocess(images: np.ndarray, size: int):
    """uint8 [V, H, W, 3] RGB -> float32 torch [1, V, 3, size, size] in [0, 1]."""
    import cv2
    import torch

    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"views must be uint8 [V, H, W, 3], got {images.dtype} {images.shape}")
    if images.shape[1:3] != (size, size):
        images = np.stack([cv2.resize(v, (size, size), interpolation=cv2.INTER_AREA) for v in images])
    t = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)  # [V, 3, H, W]
    return (t.float() / 255.0).unsqueeze(0)  # [1, V, 3, H, W]


def policy_obs(policy, images: np.ndarray, view_names: list[str], instruction: str,
               joint_positions: np.ndarray) -> dict[str, Any]:
    """An observation message's arrays -> the policy's observation dict (batch of one)."""
    import torch

    cfg = policy.config
    if list(view_names) != list(cfg.camera_names):
        raise ValueError(f"observation views {list(view_names)} != policy cameras {list(cfg.camera_names)}")
    state_dim = cfg.expert.state_dim
    if joint_positions.shape != (state_dim,):
        raise ValueError(f"observation joint state has {joint_positions.size} positions, the policy "
                         f"needs {state_dim}")
    return {"images": preprocess(images, cfg.image_size), "instruction": [instruction],
            "state": torch.from_numpy(joint_positions.astype(np.float32)).unsqueeze(0)}  # [1, d_s]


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
    """actions [1, T, d_a] -> trajectory_msgs/JointTrajectory (DESIGN.md section 3)."""
    from mix3d_core.data.messages import action_chunk_msg

    cfg = policy.config
    arr = actions[0].detach().float().cpu().numpy()  # [T, d_a]
    check_finite(arr)  # the robot boundary: a NaN chunk is never published, whatever made it
    if cfg.action_names[-1] == "gripper":
        # the gripper is absolute in [0, 1] (docs/interfaces.md); flow-matching samples overshoot
        # its ends by a few percent, and a chunk on the wire must stay in the documented range
        arr = arr.copy()  # the numpy view shares the caller's tensor
        arr[:, -1] = np.clip(arr[:, -1], 0.0, 1.0)
    return action_chunk_msg(arr, stamp_ns, dt=cfg.control_dt, names=cfg.action_names)
