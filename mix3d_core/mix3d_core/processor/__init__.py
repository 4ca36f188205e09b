"""One observation processor, in the style of openpi's transforms / LeRobot's processors: every
path from a robot frame to the model and from the model to the wire goes through these steps.

- images (`image`): resize with one rule, uint8 -> float [0, 1], camera order;
- state (`ObservationProcessor.state`): the joint vector, checked against the policy's d_s;
- normalisation (`normalization.Normalizer`): inside the policy, stats in the checkpoint;
- chunk post-processing (`actions.postprocess_chunk`): gripper clamp before publishing.

Training data, in-process evaluation, camera_node and the ROS policy stages call these.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .actions import GRIPPER_RANGE, postprocess_chunk
from .image import images_to_tensor, prepare_view, resize_rgb, views_to_tensor


@dataclass(frozen=True)
class ObservationProcessor:
    """Observation -> batch of one for `VLAPolicy` (`sample_actions` / `encode`), for a policy's
    cameras, image size and state width. `for_policy(cfg)` builds it from a PolicyConfig."""

    camera_names: tuple[str, ...]
    image_size: int
    state_dim: int

    def __post_init__(self) -> None:
        if not self.camera_names:
            raise ValueError("ObservationProcessor.camera_names must name at least one camera")
        if self.image_size < 1 or self.state_dim < 1:
            raise ValueError(f"ObservationProcessor: image_size ({self.image_size}) and state_dim "
                             f"({self.state_dim}) must be >= 1")
        object.__setattr__(self, "camera_names", tuple(self.camera_names))

    @classmethod
    def for_policy(cls, cfg) -> "ObservationProcessor":
        return cls(tuple(cfg.camera_names), int(cfg.image_size), int(cfg.expert.state_dim))

    def state(self, positions: np.ndarray):
        """Joint positions [d_s] -> float32 torch [1, d_s]."""
        import torch

        positions = np.asarray(positions)
        if positions.shape != (self.state_dim,):
            raise ValueError(f"observation joint state has {positions.size} positions, the policy "
                             f"needs {self.state_dim}")
        return torch.from_numpy(positions.astype(np.float32)).unsqueeze(0)  # [1, d_s]

    def views(self, views: np.ndarray, view_names: Sequence[str] | None = None):
        """uint8 [V, H, W, 3] in camera order -> float32 torch [1, V, 3, s, s] in [0, 1]."""
        if view_names is not None and list(view_names) != list(self.camera_names):
            raise ValueError(f"observation views {list(view_names)} != policy cameras {list(self.camera_names)}")
        return views_to_tensor(views, self.image_size).unsqueeze(0)  # [1, V, 3, s, s]

    def __call__(self, images: Mapping[str, np.ndarray], state: np.ndarray, instruction: str) -> dict[str, Any]:
        """Per-camera images + joint state + instruction -> the policy's observation dict."""
        return {"images": images_to_tensor(images, self.camera_names, self.image_size)[None],  # [1, V, 3, s, s]
                "state": self.state(state), "instruction": [instruction]}


def policy_inputs(images: Mapping[str, np.ndarray], state: np.ndarray, instruction: str,
                  camera_names: Sequence[str], size: int) -> dict[str, Any]:
    """A batch of one for `VLAPolicy.sample_actions` (torch tensors, CPU)."""
    return ObservationProcessor(tuple(camera_names), size, int(np.asarray(state).size))(images, state, instruction)


__all__ = ["GRIPPER_RANGE", "ObservationProcessor", "images_to_tensor", "policy_inputs", "postprocess_chunk",
           "prepare_view", "resize_rgb", "views_to_tensor"]
