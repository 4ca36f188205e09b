"""Image preprocessing for VGGT, as the official `load_and_preprocess_images` does it.

"crop": width -> target (518), height keeps the aspect ratio rounded to a multiple of 14, then a
centre crop to `target` if taller. "pad": the longer side -> target, the other rounded to a multiple
of 14, then white padding to a target x target square. Output values are in [0, 1]; VGGT's
aggregator applies the ImageNet normalisation itself.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence, Union

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor

logger = logging.getLogger(__name__)

MODES = ("crop", "pad")
ImageLike = Union[str, Path, Image.Image, np.ndarray]


def resized_shape(
    height: int, width: int, *, mode: str = "crop", target_size: int = 518, patch_size: int = 14
) -> tuple[int, int]:
    """(new_height, new_width) before the crop / pad step."""
    if mode not in MODES:
        raise ValueError(f"preprocess mode must be one of {MODES}, got {mode!r}")
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    if target_size % patch_size:
        raise ValueError(f"target_size {target_size} is not a multiple of patch_size {patch_size}")
    if mode == "pad" and height > width:
        return target_size, max(patch_size, round(width * (target_size / height) / patch_size) * patch_size)
    return max(patch_size, round(height * (target_size / width) / patch_size) * patch_size), target_size


def _crop_or_pad(img: Tensor, *, mode: str, target_size: int) -> Tensor:
    """img [..., 3, h, w] -> centre-cropped height (crop) or white-padded square (pad)."""
    h, w = img.shape[-2:]
    if mode == "crop":
        if h > target_size:
            top = (h - target_size) // 2
            img = img[..., top : top + target_size, :]
        return img
    dh, dw = target_size - h, target_size - w
    if dh > 0 or dw > 0:
        img = F.pad(img, (dw // 2, dw - dw // 2, dh // 2, dh - dh // 2), mode="constant", value=1.0)
    return img


def _to_pil(image: ImageLike) -> Image.Image:
    if isinstance(image, (str, Path)):
        if not Path(image).is_file():
            raise FileNotFoundError(f"image file not found: {image}")
        image = Image.open(image)
        image.load()
    elif isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
            raise ValueError(f"numpy images must be uint8 [H, W, 3|4], got {image.dtype} {image.shape}")
        image = Image.fromarray(image)
    elif not isinstance(image, Image.Image):
        raise TypeError(f"unsupported image type {type(image).__name__}")
    if image.mode == "RGBA":
        # transparent pixels become white, as the official loader does
        background = Image.new("RGBA", image.size, (255, 255, 255, 255))
        image = Image.alpha_composite(background, image)
    return image.convert("RGB")


def preprocess_images(
    images: Sequence[ImageLike],
    *,
    mode: str = "crop",
    target_size: int = 518,
    patch_size: int = 14,
) -> Tensor:
    """Paths / PIL images / uint8 [H, W, 3|4] arrays -> Tensor [N, 3, H', W'] in [0, 1].

    Images of different resulting shapes are white-padded to the largest (with a warning), so the
    batch stacks; both sides of the output are multiples of `patch_size`.
    """
    if len(images) == 0:
        raise ValueError("preprocess_images needs at least one image")
    out = []
    for image in images:
        pil = _to_pil(image)
        nh, nw = resized_shape(pil.height, pil.width, mode=mode, target_size=target_size, patch_size=patch_size)
        pil = pil.resize((nw, nh), Image.Resampling.BICUBIC)
        img = torch.from_numpy(np.asarray(pil, dtype=np.float32) / 255.0).permute(2, 0, 1)  # [3, h, w]
        out.append(_crop_or_pad(img, mode=mode, target_size=target_size))
    shapes = {tuple(t.shape[-2:]) for t in out}
    if len(shapes) > 1:
        logger.warning("preprocess_images: different shapes %s, padding to the largest", sorted(shapes))
        mh, mw = max(s[0] for s in shapes), max(s[1] for s in shapes)
        out = [_pad_to(t, mh, mw) for t in out]
    return torch.stack(out)  # [N, 3, H', W']


def _pad_to(img: Tensor, height: int, width: int) -> Tensor:
    dh, dw = height - img.shape[-2], width - img.shape[-1]
    return F.pad(img, (dw // 2, dw - dw // 2, dh // 2, dh - dh // 2), mode="constant", value=1.0)


def resize_images(images: Tensor, *, mode: str = "crop", target_size: int = 518, patch_size: int = 14) -> Tensor:
    """Batched tensor path: float [..., 3, H, W] in [0, 1] -> [..., 3, H', W'] (same rule as above).

    Uses antialiased bicubic interpolation (close to, not bit-equal with, PIL's bicubic) so camera
    frames already on the GPU need no round trip through PIL.
    """
    if images.ndim < 3 or images.shape[-3] != 3:
        raise ValueError(f"resize_images expects [..., 3, H, W], got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise ValueError(f"resize_images expects float images in [0, 1], got {images.dtype}")
    lead = images.shape[:-3]
    h, w = images.shape[-2:]
    nh, nw = resized_shape(h, w, mode=mode, target_size=target_size, patch_size=patch_size)
    flat = images.reshape(-1, 3, h, w)  # [N, 3, H, W]
    if (nh, nw) != (h, w):
        flat = F.interpolate(flat, size=(nh, nw), mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)
    flat = _crop_or_pad(flat, mode=mode, target_size=target_size)
    return flat.reshape(*lead, 3, *flat.shape[-2:])
