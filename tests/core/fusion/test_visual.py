"""`visual`: vision-encoder tokens query VGGT tokens, T' = LN(T + CrossAttn(T, T3D, T3D))."""
from __future__ import annotations

import pytest
import torch
from mllm_scheme_checks import (B, INSTRUCTIONS, check_detach_restores,  # noqa: F401
                                check_one_step_trains_every_param, geo, images, make, mllm, run)


def test_visual_tokens_rewritten_before_the_llm(mllm, images, geo):
    s = make("visual")
    batch = mllm.prepare(images, INSTRUCTIONS)
    with torch.no_grad():
        base = mllm.encode(images, INSTRUCTIONS)
        t2d = mllm.vision_encoder(batch.pixel_values, grid_thw=batch.image_grid_thw).pooler_output
        s.attach(mllm)
        s.begin(geo)
        fused = mllm.embed(batch)
        out, cond = run(s, mllm, images, geo)
        s.detach()
        q = t2d.reshape(B, -1, t2d.shape[-1])  # [B, V*n, D]
        t3d = s.w_proj(geo)
        expect = s.norm(q + s.attn(q, t3d, t3d, need_weights=False)[0])
    torch.testing.assert_close(fused.embeds[fused.visual_mask], expect.reshape(-1, expect.shape[-1]))
    assert out.hidden.shape == base.hidden.shape and cond.tokens[0].shape == base.hidden.shape
    # tokens before the first image are untouched; from the images on, states change
    first = int(base.visual_mask[0].nonzero()[0])
    torch.testing.assert_close(out.hidden[:, :first], base.hidden[:, :first])
    assert not torch.allclose(out.hidden[:, first:], base.hidden[:, first:])


def test_needs_geo(mllm):
    with pytest.raises(ValueError, match="visual"):
        make("visual").begin(None)


def test_detach_restores_mllm(mllm, images, geo):
    check_detach_restores(make("visual"), mllm, images, geo, changes_hidden=True)


def test_one_step_trains(mllm, images, geo):
    check_one_step_trains_every_param(make("visual"), mllm, images, geo)
