"""`tokens3d`: learnable <|vggt|> token aligned to pooled VGGT features; no VGGT at inference."""
from __future__ import annotations

import torch
from mllm_scheme_checks import (B, D, INSTRUCTIONS, check_detach_restores,  # noqa: F401
                                check_one_step_trains_every_param, geo, images, make, mllm, run,
                                run_inference_without_geo)


def test_token_appended_and_align_loss(mllm, images, geo):
    s = make("tokens3d", align_weight=0.3)
    with torch.no_grad():
        base = mllm.encode(images, INSTRUCTIONS)
        s.attach(mllm)
        out, cond = run(s, mllm, images, geo)
        s.detach()
    assert out.hidden.shape == (B, base.hidden.shape[1] + 1, D)
    lengths = base.mask.sum(1)
    assert s._index[:, 0].tolist() == lengths.tolist()
    assert out.inserted_mask.sum().item() == B
    for b in range(B):
        k = int(lengths[b])
        torch.testing.assert_close(out.hidden[b, :k], base.hidden[b, :k], atol=1e-5, rtol=1e-5)
    h = s.vggt_hidden(out)
    assert torch.equal(h, out.hidden[torch.arange(B), lengths])
    loss = s.aux_losses()["align"]
    cos = torch.nn.functional.cosine_similarity(s.w_align(h), s.w_proj(geo.mean(1)), dim=-1)
    torch.testing.assert_close(loss, (1 - cos).mean())
    assert 0.0 <= loss.item() <= 2.0 and s.aux_weights() == {"align": 0.3}
    assert cond.tokens[0].shape == out.hidden.shape


def test_inference_without_geo(mllm, images):
    s, out, cond = run_inference_without_geo("tokens3d", mllm, images)
    assert out.inserted_mask.sum().item() == B
    assert torch.isfinite(cond.tokens[0]).all()


def test_detach_restores_mllm(mllm, images, geo):
    check_detach_restores(make("tokens3d"), mllm, images, geo, changes_hidden=True)


def test_one_step_trains(mllm, images, geo):
    check_one_step_trains_every_param(make("tokens3d"), mllm, images, geo)
