"""`spatial_forcing`: layer-k visual tokens aligned to resampled VGGT features; inference-free."""
from __future__ import annotations

import torch
from mllm_scheme_checks import (B, C2, INSTRUCTIONS, V, check_detach_restores,  # noqa: F401
                                check_one_step_trains_every_param, geo, images, make, mllm, run,
                                run_inference_without_geo)

from mix3d_core.fusion.spatial_forcing import geo_on_visual_grid, sincos_2d


def test_geo_resampled_to_visual_grid():
    g = torch.randn(B, V * 16, C2)
    torch.testing.assert_close(geo_on_visual_grid(g, V, (4, 4)), g)  # same grid: untouched
    # a per-view constant field stays that constant after resampling 6x6 -> 4x4
    const = torch.arange(B * V, dtype=torch.float32).view(B, V, 1, 1).expand(B, V, 36, C2)
    out = geo_on_visual_grid(const.reshape(B, V * 36, C2), V, (4, 4))
    torch.testing.assert_close(out.view(B, V, 16, C2), const[:, :, :16])
    # non-square: 3x6 VGGT grid onto 2x4 visual tokens
    assert geo_on_visual_grid(torch.randn(1, 18, C2), 1, (2, 4)).shape == (1, 8, C2)
    pe = sincos_2d(4, 4, C2)
    assert pe.shape == (16, C2) and torch.unique(pe, dim=0).shape[0] == 16


def test_loss_in_training_and_mllm_unchanged(mllm, images, geo):
    s = make("spatial_forcing", layer_index=0, align_weight=0.7)
    with torch.no_grad():
        base = mllm.encode(images, INSTRUCTIONS)
        s.attach(mllm)
        s.train()
        out, cond = run(s, mllm, images, geo)
        s.detach()
    # the hook only reads: hidden states are the plain MLLM's
    torch.testing.assert_close(out.hidden, base.hidden)
    loss = s.aux_losses()["align"]
    assert loss.dim() == 0 and 0.0 <= loss.item() <= 2.0
    assert s.aux_weights() == {"align": 0.7} and s.hooked_layer == 0


def test_inference_without_geo(mllm, images):
    s, out, cond = run_inference_without_geo("spatial_forcing", mllm, images)
    assert s._captured is None
    assert cond.tokens[0].shape == out.hidden.shape


def test_detach_restores_mllm(mllm, images, geo):
    check_detach_restores(make("spatial_forcing"), mllm, images, geo, changes_hidden=False)


def test_one_step_trains(mllm, images, geo):
    check_one_step_trains_every_param(make("spatial_forcing"), mllm, images, geo)
