"""One conversion from robot observations to policy inputs, shared by training data, evaluation
and the ROS nodes, so that every path resizes and scales images identically.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np


def resize_rgb(image: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, 3] -> uint8 [h, w, 3] with OpenCV area interpolation (anti-aliased when
    shrinking, which is the common case: 224 px camera -> policy size)."""
    import cv2

    h, w = (size, size) if isinstance(size, int) else size
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB image [H, W, 3], got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"expected uint8 RGB, got {image.dtype}")
    if image.shape[:2] == (h, w):
        return image
    interp = cv2.INTER_AREA if image.shape[0] >= h else cv2.INTER_LINEAR
    return cv2.resize(image, (w, h), interpolation=interp)


def images_to_array(images: Mapping[str, np.ndarray], camera_names: Sequence[str],
                    size: int | tuple[int, int]) -> np.ndarray:
    """Per-camera uint8 RGB images -> float32 [V, 3, h, w] in [0, 1], in `camera_names` order."""
    missing = [n for n in camera_names if n not in images]
    if missing:
        raise KeyError(f"observation lacks camera(s) {missing}; has {sorted(images)}")
    views = [resize_rgb(np.asarray(images[n]), size) for n in camera_names]
    arr = np.stack(views).astype(np.float32) / 255.0                     # [V, h, w, 3]
    return np.ascontiguousarray(arr.transpose(0, 3, 1, 2))                # [V, 3, h, w]


def policy_inputs(images: Mapping[str, np.ndarray], state: np.ndarray, instruction: str,
                  camera_names: Sequence[str], size: int | tuple[int, int]) -> dict:
    """A batch of one for `VLAPolicy.sample_actions` (torch tensors, CPU)."""
    import torch

    views = images_to_array(images, camera_names, size)
    return {
        "images": torch.from_numpy(views)[None],                                  # [1, V, 3, h, w]
        "state": torch.as_tensor(np.asarray(state, dtype=np.float32))[None],      # [1, d_s]
        "instruction": [instruction],
    }
