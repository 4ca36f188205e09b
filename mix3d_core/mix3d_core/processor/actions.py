"""Chunk post-processing on the way out of the policy: raw-unit actions -> what goes on the wire.

The policy itself unnormalises (`VLAPolicy.denoise` returns raw units with the checkpoint's
stats); this step applies the action-space rules the robot side relies on. The gripper is
absolute in `GRIPPER_RANGE` (docs/interfaces.md); flow-matching samples overshoot its ends by a
few percent, and a chunk on the wire must stay in the documented range. The robot-side executor
(sim_bridge.chunk_executor) clamps to the same range again as a safety net, from this constant.
The range is the embodiment's (`Embodiment.gripper_range`); `GRIPPER_RANGE` is the WidowX's.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mix3d_core.contract.embodiment import GRIPPER as GRIPPER_NAME
from mix3d_core.contract.robots import WIDOWX

GRIPPER_RANGE = WIDOWX.gripper_range  # absolute gripper command: 0 = open, 1 = closed


def postprocess_chunk(actions: np.ndarray, action_names: Sequence[str],
                      gripper_range: tuple[float, float] | None = GRIPPER_RANGE) -> np.ndarray:
    """actions [T, d_a] raw units -> [T, d_a] ready to publish (a copy when anything changes).
    The gripper, when it is the last action dimension, is clamped to `gripper_range` (the
    default is the WidowX's; `embodiment_postprocess` passes an embodiment's, None = no clamp)."""
    if actions.ndim != 2 or actions.shape[1] != len(action_names):
        raise ValueError(f"chunk must be [T, {len(action_names)}] for actions {list(action_names)}, "
                         f"got {actions.shape}")
    if gripper_range is not None and action_names and action_names[-1] == GRIPPER_NAME:
        actions = actions.copy()  # the caller's array may be a view of a tensor
        actions[:, -1] = np.clip(actions[:, -1], *gripper_range)
    return actions


def embodiment_postprocess(actions: np.ndarray, spec) -> np.ndarray:
    """`postprocess_chunk` by an `Embodiment`: its action names, and its gripper range when its
    action space has an absolute gripper (a joint-position gripper is left as the joint it is)."""
    return postprocess_chunk(actions, spec.action_names, spec.gripper_range if spec.action.gripper else None)


__all__ = ["GRIPPER_NAME", "GRIPPER_RANGE", "embodiment_postprocess", "postprocess_chunk"]
