"""Position codes for VGGT tokens: the fixed 2D sin-cos code and the policy's per-view code."""
from __future__ import annotations

import math

import pytest
import torch

from mix3d_core.models.token_positions import GeoPositionCode, patch_position_code, sincos_1d, sincos_2d


def test_sincos_1d_matches_the_formula():
    pos = torch.tensor([0.0, 3.0])
    code = sincos_1d(pos, 8)  # [2, 8]
    for k in range(4):
        w = 10000.0 ** (-k / 4)
        assert code[1, k].item() == pytest.approx(math.sin(3.0 * w), abs=1e-6)
        assert code[1, 4 + k].item() == pytest.approx(math.cos(3.0 * w), abs=1e-6)
    assert torch.equal(code[0, :4], torch.zeros(4)) and torch.equal(code[0, 4:], torch.ones(4))


def test_sincos_2d_rows_and_columns_use_separate_halves():
    code = sincos_2d(3, 4, 16).reshape(3, 4, 16)
    assert torch.equal(code[1, 0, :8], code[1, 3, :8])  # same row -> same row half
    assert torch.equal(code[0, 2, 8:], code[2, 2, 8:])  # same column -> same column half
    assert not torch.equal(code[0, 0], code[0, 1])


def test_patch_position_code_is_unique_per_token_and_view():
    code = patch_position_code(2, 4, 4, 32)  # [32, 32]
    assert code.shape == (32, 32)
    dists = torch.cdist(code, code) + torch.eye(32) * 1e3
    assert dists.min() > 1e-3  # no two tokens (of either view) share a code


def test_geo_position_code_adds_code_and_view_embedding():
    pe = GeoPositionCode(num_views=2, grid=4, dim=16)
    with torch.no_grad():
        pe.view_embed[1] = 1.0
    geo = torch.zeros(3, 32, 16)
    out = pe(geo)
    assert torch.allclose(out[0, :16], sincos_2d(4, 4, 16))
    assert torch.allclose(out[0, 16:], sincos_2d(4, 4, 16) + 1.0)
    with pytest.raises(ValueError, match=r"\[B, 32, 16\]"):
        pe(torch.zeros(1, 8, 16))
    assert "code" not in pe.state_dict()  # deterministic: rebuilt from the config, not saved
