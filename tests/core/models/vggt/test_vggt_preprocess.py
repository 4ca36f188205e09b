"""Official-style image preprocessing: width 518, sides multiples of 14, crop or pad."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from mix3d_core.models.vggt import preprocess_images, resize_images, resized_shape


def _img(w: int, h: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    "hw, mode, want",
    [((480, 640), "crop", (392, 518)), ((1000, 500), "crop", (1036, 518)), ((480, 640), "pad", (392, 518)),
     ((640, 480), "pad", (518, 392)), ((128, 128), "crop", (518, 518))],
)
def test_resized_shape_follows_official_rule(hw, mode, want) -> None:
    assert resized_shape(*hw, mode=mode) == want
    assert all(s % 14 == 0 for s in resized_shape(*hw, mode=mode))


def test_crop_mode_landscape_and_tall(tmp_path: Path) -> None:
    Image.fromarray(_img(640, 480)).save(tmp_path / "a.png")
    out = preprocess_images([tmp_path / "a.png"])
    assert out.shape == (1, 3, 392, 518) and out.dtype == torch.float32
    assert 0.0 <= out.min() and out.max() <= 1.0
    tall = preprocess_images([_img(500, 1000)])  # resized to 518x1036, centre-cropped to 518
    assert tall.shape == (1, 3, 518, 518)


def test_pad_mode_makes_white_padded_square() -> None:
    out = preprocess_images([_img(640, 480)], mode="pad")
    assert out.shape == (1, 3, 518, 518)
    pad = (518 - 392) // 2
    assert torch.all(out[:, :, :pad] == 1.0) and torch.all(out[:, :, -pad:] == 1.0)


def test_mixed_shapes_are_padded_to_the_largest() -> None:
    out = preprocess_images([_img(640, 480), _img(640, 360, seed=1)])
    assert out.shape == (2, 3, 392, 518)


def test_rgba_transparent_becomes_white() -> None:
    rgba = np.zeros((100, 140, 4), dtype=np.uint8)  # fully transparent black
    out = preprocess_images([rgba])
    assert torch.allclose(out, torch.ones_like(out))


def test_pil_input_and_tiny_target() -> None:
    out = preprocess_images([Image.fromarray(_img(224, 224))], target_size=112)
    assert out.shape == (1, 3, 112, 112)


def test_tensor_path_matches_pil_path_closely() -> None:
    arr = _img(320, 240)
    ref = preprocess_images([arr])  # [1, 3, 392, 518]
    batch = torch.from_numpy(arr).permute(2, 0, 1).float().div(255)[None, None]  # [1, 1, 3, 240, 320]
    got = resize_images(batch)
    assert got.shape == (1, 1, 3, 392, 518)
    assert (got[0] - ref).abs().mean() < 0.02


@pytest.mark.parametrize(
    "call, err, match",
    [(lambda: preprocess_images([]), ValueError, "at least one"),
     (lambda: preprocess_images(["/nonexistent/x.png"]), FileNotFoundError, "nonexistent"),
     (lambda: preprocess_images([np.zeros((4, 4), np.uint8)]), ValueError, "uint8"),
     (lambda: preprocess_images([_img(10, 10)], mode="stretch"), ValueError, "mode"),
     (lambda: resize_images(torch.zeros(1, 3, 8, 8, dtype=torch.uint8)), ValueError, "float")],
)
def test_bad_inputs(call, err, match) -> None:
    with pytest.raises(err, match=match):
        call()
