"""Shared fixtures: a tiny VGGT built once per module (seeded, eval mode)."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.vggt import VGGT, VGGTConfig


@pytest.fixture(scope="module")
def tiny_vggt() -> VGGT:
    torch.manual_seed(0)
    model = VGGT(VGGTConfig.tiny()).eval()
    # The official init puts special tokens at ~1e-6; make them large enough to matter in tests.
    with torch.no_grad():
        model.aggregator.camera_token.normal_()
        model.aggregator.register_token.normal_()
    return model
