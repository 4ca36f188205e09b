"""The one image rule from a camera frame to the policy's input tensor.

Resize (`resize_rgb`): OpenCV INTER_AREA when shrinking (anti-aliased), INTER_LINEAR when
enlarging (area interpolation only replicates pixels there); whether a frame shrinks is judged on
its height. Then uint8 -> float32 in [0, 1], views in the policy's camera order, channels first
(`views_to_tensor`). Training data (`BagDataset.frame`), in-process evaluation (`policy_inputs`),
camera_node (`prepare_view`) and the policy stages (`mix3d_ros.nodes.policy_io.preprocess`) all call
these functions, so a frame reaches the model as the same tensor on every path; a view already
at the target size passes through unchanged, so camera_node's resize and the stage's are one
resize, not two (the graph sets camera_node's `image_size` to the policy's).

`resize_rgb`'s source is part of the feature-cache key (`data.feature_cache`): editing its text
invalidates every cached VGGT / MLLM feature, so change it only to change the rule.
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


def prepare_view(rgb: np.ndarray, size: int) -> np.ndarray:
    """A camera view as the nodes publish it: uint8 [size, size, 3] (``size`` 0 keeps the frame's
    own size), C-contiguous for the wire."""
    if rgb.ndim != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"zero-size view {rgb.shape}")
    if size:
        rgb = resize_rgb(np.ascontiguousarray(rgb), size)
    return np.ascontiguousarray(rgb)


def views_to_tensor(views: np.ndarray | Sequence[np.ndarray], size: int | tuple[int, int]):
    """uint8 RGB views ([V, H, W, 3], or V arrays [H_v, W_v, 3] of any sizes) -> float32 torch
    [V, 3, h, w] in [0, 1], each view resized once by `resize_rgb`."""
    import torch

    if isinstance(views, np.ndarray) and (views.ndim != 4 or views.shape[-1] != 3):
        raise ValueError(f"views must be uint8 [V, H, W, 3], got {views.dtype} {views.shape}")
    if any(np.asarray(v).dtype != np.uint8 for v in views):
        raise ValueError(f"views must be uint8 RGB, got {[np.asarray(v).dtype for v in views]}")
    arr = np.stack([resize_rgb(np.asarray(v), size) for v in views])                   # [V, h, w, 3]
    return torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)              # [V, 3, h, w]


def images_to_tensor(images: Mapping[str, np.ndarray], camera_names: Sequence[str],
                     size: int | tuple[int, int]):
    """Per-camera uint8 RGB images -> float32 torch [V, 3, h, w] in [0, 1], in `camera_names` order."""
    missing = [n for n in camera_names if n not in images]
    if missing:
        raise KeyError(f"observation lacks camera(s) {missing}; has {sorted(images)}")
    return views_to_tensor([images[n] for n in camera_names], size)  # [V, 3, h, w]
