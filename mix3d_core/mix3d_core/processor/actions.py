"""Chunk post-processing on the way out of the policy: raw-unit actions -> what goes on the wire.

The policy itself unnormalises (`VLAPolicy.denoise` returns raw units with the checkpoint's
stats); this step applies the action-space rules the robot side relies on. The gripper is
absolute in `GRIPPER_RANGE` (docs/interfaces.md); flow-matching samples overshoot its ends by a
few percent, and a chunk on the wire must stay in the documented range. The robot-side executor
(sim_bridge.chunk_executor) clamps to the same range again as a safety net, from this constant.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

GRIPPER_RANGE = (0.0, 1.0)  # absolute gripper command: 0 = open, 1 = closed
GRIPPER_NAME = "gripper"


def postprocess_chunk(actions: np.ndarray, action_names: Sequence[str]) -> np.ndarray:
    """actions [T, d_a] raw units -> [T, d_a] ready to publish (a copy when anything changes).
    The gripper, when it is the last action dimension, is clamped to GRIPPER_RANGE."""
    if actions.ndim != 2 or actions.shape[1] != len(action_names):
        raise ValueError(f"chunk must be [T, {len(action_names)}] for actions {list(action_names)}, "
                         f"got {actions.shape}")
    if action_names and action_names[-1] == GRIPPER_NAME:
        actions = actions.copy()  # the caller's array may be a view of a tensor
        actions[:, -1] = np.clip(actions[:, -1], *GRIPPER_RANGE)
    return actions


__all__ = ["GRIPPER_NAME", "GRIPPER_RANGE", "postprocess_chunk"]
